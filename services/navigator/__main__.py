"""``python -m services.navigator`` starts the same thing as ``apfnav navigator``."""

from apfnav.cli import run_command

raise SystemExit(run_command("navigator"))
