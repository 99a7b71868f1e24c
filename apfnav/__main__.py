"""``python -m apfnav`` is the ``apfnav`` command."""

from apfnav.cli import main

raise SystemExit(main())
