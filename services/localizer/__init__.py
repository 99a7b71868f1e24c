"""The localizer: the robot's pose on the map from scans matched to it (common/localize.py; its shell)."""
