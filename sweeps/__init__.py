"""Experiment grids and their scheduling (the only user of ray)."""
