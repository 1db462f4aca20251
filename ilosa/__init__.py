"""ILoSA core: Gaussian-process policy of attractor and stiffness (Franzese et al., IROS 2021).

Pure numpy/scipy. Public names::

    from ilosa import Policy, PolicyConfig, PolicyCommand, CorrectionResult, IlosaError
    from ilosa.gp import GaussianProcess
"""

# The public names load on first use (PEP 562): a process that needs only the errors or the configs does not
# pay for scipy's linear algebra.
from .lazy import lazy_names

_PUBLIC = {
    "CorrectionResult": ".commands", "PolicyCommand": ".commands", "PolicyCommandBatch": ".commands",
    "PolicyConfig": ".config", "ConfigError": ".errors", "IlosaError": ".errors", "InputError": ".errors",
    "ModelFileError": ".errors", "NumericalError": ".errors", "SchemaError": ".errors", "Policy": ".policy",
}

__all__ = [
    "Policy", "PolicyConfig", "PolicyCommand", "PolicyCommandBatch", "CorrectionResult",
    "IlosaError", "ConfigError", "InputError", "ModelFileError", "NumericalError", "SchemaError",
]


__getattr__, __dir__ = lazy_names(__name__, _PUBLIC, globals())
