"""Rerun bridge: logs the robot's namespace to Rerun (file, native viewer, web viewer)."""
