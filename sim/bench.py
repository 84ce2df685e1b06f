"""Benchmarks of the simulator-side pieces, returning JSON-ready dicts (medians of repeats)."""

from __future__ import annotations

import platform
import statistics
import time


def machine() -> dict:
    import os

    return {"python": platform.python_version(), "machine": platform.machine(),
            "cpus": os.cpu_count()}


def bench_generator(n: int = 200, repeats: int = 5, seed: int = 0) -> dict:
    """Scenarios/s of `generate_scenarios` in this process (one core), warm-up excluded."""
    from sim.generator import generate_scenarios

    list(generate_scenarios(4, seed=seed + 10_000))
    rates = []
    for r in range(repeats):
        start = time.perf_counter()
        count = sum(1 for _ in generate_scenarios(n, seed=seed + r))
        rates.append(count / (time.perf_counter() - start))
    return {
        "benchmark": "generate",
        "scenarios_per_repeat": n,
        "repeats": repeats,
        "scenarios_per_s_median": statistics.median(rates),
        "scenarios_per_s_all": rates,
        **machine(),
    }
