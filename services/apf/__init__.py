"""Artificial potential field planner: odometry → desired pose."""
