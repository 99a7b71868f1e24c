"""Shared pieces of apfnav: messages, keys, Zenoh session setup, scenarios, clock."""
