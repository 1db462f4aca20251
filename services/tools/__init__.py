"""Programs that load or measure a running system, not part of it: ``soak`` (the realtime system for N
minutes), ``fuzz`` (every subscribed key flooded with malformed messages) and ``viz_bench`` (the demo
with and without a Foxglove client). Each is ``python -m services.tools.<name>``."""
