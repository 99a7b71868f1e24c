"""``python -m services.sim`` starts the same thing as ``apfnav sim``."""

from apfnav.cli import run_command

raise SystemExit(run_command("sim"))
