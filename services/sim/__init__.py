"""Waffle Pi simulator: kinematics, world, collisions; owns sim time."""
