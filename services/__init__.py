"""apfnav's processes: each is a pure core plus a thin Zenoh shell."""

from apfnav._layout import alias_top_level

alias_top_level(__name__)  # `import services.x` (from the repository root) is `import apfnav.services.x`
