"""``python -m services.localizer`` starts the same thing as ``apfnav localize``."""

from apfnav.cli import run_command

raise SystemExit(run_command("localize"))
