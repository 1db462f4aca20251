"""``python -m services.franka`` = ``ilosa plant --backend franka``."""

from .backend import main

raise SystemExit(main())
