"""apfnav's processes: each is a pure core plus a thin Zenoh shell."""
