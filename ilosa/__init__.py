"""ILoSA core: Gaussian-process policy of attractor and stiffness (Franzese et al., IROS 2021).

Pure numpy/scipy. Public names::

    from ilosa import Policy, PolicyConfig, PolicyCommand, CorrectionResult, IlosaError
    from ilosa.gp import GaussianProcess
"""

from .commands import CorrectionResult, PolicyCommand, PolicyCommandBatch
from .config import PolicyConfig
from .errors import ConfigError, IlosaError, InputError, ModelFileError, NumericalError, SchemaError
from .policy import Policy

__all__ = [
    "Policy", "PolicyConfig", "PolicyCommand", "PolicyCommandBatch", "CorrectionResult",
    "IlosaError", "ConfigError", "InputError", "ModelFileError", "NumericalError", "SchemaError",
]
