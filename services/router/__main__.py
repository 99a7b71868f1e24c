"""``python -m services.router`` starts the same thing as ``apfnav router``."""

from apfnav.cli import run_command

raise SystemExit(run_command("router"))
