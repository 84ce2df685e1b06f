"""Gymnasium and PettingZoo adapters of the simulator (the optional [gym] group)."""
