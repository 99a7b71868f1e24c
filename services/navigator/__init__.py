"""The navigator: the one owner of a goal's life (core.py; its shell comes with the goal contract)."""
