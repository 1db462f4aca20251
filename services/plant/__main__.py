"""``python -m services.plant [--backend NAME] ...``: the same as ``ilosa plant`` (:func:`services.plant.sim.main`)."""

from .sim import main

raise SystemExit(main())
