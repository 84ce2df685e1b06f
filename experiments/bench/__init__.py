"""Benchmark bodies of `spiced bench train` and `spiced bench gym` (torch, Gymnasium)."""
