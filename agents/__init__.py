"""Learned controllers: residual RL on top of the classical laws."""
