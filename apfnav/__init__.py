"""apfnav: APF obstacle avoidance + Lyapunov control for a TurtleBot3 Waffle Pi, over Zenoh.

The distribution installs ``common/`` and ``services/`` as ``apfnav.common`` and
``apfnav.services`` (see pyproject.toml), so the generic folder names never
clash with other distributions. In a source checkout that is not installed,
the two folders sit beside this one; extending ``__path__`` makes the same
``apfnav.common`` imports work there too.
"""

from pathlib import Path

_here = Path(__file__).resolve().parent
if not (_here / "common").is_dir() and (_here.parent / "common" / "__init__.py").is_file():
    __path__.append(str(_here.parent))

__version__ = "0.1.0"
