"""``python -m services.rerun_bridge`` starts the same thing as ``apfnav bridge``."""

from apfnav.cli import run_command

raise SystemExit(run_command("bridge"))
