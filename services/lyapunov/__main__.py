"""``python -m services.lyapunov`` starts the same thing as ``apfnav lyapunov``."""

from apfnav.cli import run_command

raise SystemExit(run_command("lyapunov"))
