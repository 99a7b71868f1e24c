"""Shared pieces of apfnav: messages, keys, Zenoh session setup, scenarios, clock."""

from apfnav._layout import alias_top_level

alias_top_level(__name__)  # `import common.x` (from the repository root) is `import apfnav.common.x`
