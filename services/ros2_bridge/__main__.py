"""``python -m services.ros2_bridge``: run the ROS 2 plant backend (see :mod:`.bridge`)."""

from .bridge import main

if __name__ == "__main__":
    raise SystemExit(main())
