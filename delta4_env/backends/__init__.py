"""Backends: the robot behind the environment."""
