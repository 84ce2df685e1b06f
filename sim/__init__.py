"""Driving simulator and scenario data: numpy + numba only (never torch, ray or mlflow)."""
