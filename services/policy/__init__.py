"""The policy wing: ``server`` (``ilosa policy``: the process), ``store`` (its model file, the journal of
corrections against it and the demonstrations beside it), ``config`` (its settings and options),
``ingress`` (the realtime slots), ``feedback_gate`` (a replayed feedback message applied once),
``background`` (its jobs off the control thread), ``query_kernel`` (the compiled policy query, its numba code in
``query_jit``), ``teaching`` (the teaching session's modes and rules, with
no transport) and the two file formats it keeps, ``journal`` and ``demos``."""
