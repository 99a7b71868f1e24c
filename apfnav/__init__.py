"""apfnav: APF obstacle avoidance + Lyapunov control for a TurtleBot3 Waffle Pi, over Zenoh.

The distribution installs ``common/``, ``services/`` and ``tools/`` as
``apfnav.common``, ``apfnav.services`` and ``apfnav.tools`` (see pyproject.toml),
so the generic folder names never clash with other distributions. In a source
checkout the three folders sit beside this one; :mod:`apfnav._layout` maps the
same names onto them there, exactly those three and nothing else.
"""

from pathlib import Path

from apfnav import _layout

if not (Path(__file__).resolve().parent / "common").is_dir():
    _layout.map_source_checkout(Path(__file__).resolve().parent.parent)

__version__ = "0.1.0"
