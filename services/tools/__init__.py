"""Programs that load or measure a running system, not part of it: ``bench`` (the control loop: the tick in
process, the realtime state→command latency, the lockstep tick), ``transport_floor`` (the floors beneath
it), ``soak`` (the realtime system for N minutes), ``fuzz`` (every subscribed key flooded with malformed
messages) and ``viz_bench`` (the demo with and without a Foxglove client). Each is
``python -m services.tools.<name>``."""
