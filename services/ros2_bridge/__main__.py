"""``python -m services.ros2_bridge`` starts the same thing as ``apfnav ros2``."""

from apfnav.cli import run_command

raise SystemExit(run_command("ros2"))
