"""Tools: commands a user runs against the graph (not members of it): run, bench, goal, health, certs, report, view."""

from apfnav._layout import alias_top_level

alias_top_level(__name__)  # `import tools.x` (from the repository root) is `import apfnav.tools.x`
