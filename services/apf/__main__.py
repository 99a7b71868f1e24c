"""``python -m services.apf`` starts the same thing as ``apfnav apf``."""

from apfnav.cli import run_command

raise SystemExit(run_command("apf"))
