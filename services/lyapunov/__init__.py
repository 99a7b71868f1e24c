"""Lyapunov motion controller: desired pose → cmd_vel, with the goal checker."""
