"""`spiced bench generate`: procedural scenarios per second (medians of repeats)."""

from __future__ import annotations

from contextlib import nullcontext

from sim.bench.harness import Stopwatch, machine, median, tick
from sim.generator import generate_scenarios
from sim.generator.parallel import scene_pool


def bench_generator(n: int = 200, repeats: int = 5, seed: int = 0, on_progress=None,
                    workers: int = 1) -> dict:
    """Scenarios/s (wall) of `generate_scenarios` with `workers` processes (1: in this
    process), warm-up excluded. `on_progress(done, repeats + 1)` is called after the warm-up
    and after each repeat.

    The warm-up generates a full repeat's worth of scenes so that numba compilation (or, with
    workers, the pool's start and each worker's first kernels) is done before timing; the
    repeats share that pool. CPU time is this process's, so the CPU rate is reported for one
    worker only (with more, the work is the workers')."""
    with (scene_pool(workers) if workers > 1 else nullcontext()) as pool:
        with Stopwatch() as warm:
            list(generate_scenarios(n, seed=seed + 10_000, workers=workers, pool=pool))
        tick(on_progress, 1, repeats + 1)
        rates, cpu_rates = [], []
        for r in range(repeats):
            with Stopwatch() as watch:
                count = sum(1 for _ in generate_scenarios(n, seed=seed + r, workers=workers,
                                                          pool=pool))
            rates.append(count / watch.wall_s)
            # CPU time of this process: what one core delivers when the machine is shared.
            cpu_rates.append(count / max(watch.cpu_s, 1e-9))
            tick(on_progress, r + 2, repeats + 1)
    return {
        "benchmark": "generate",
        "scenarios_per_repeat": n,
        "repeats": repeats,
        "workers": workers,
        "scenarios_per_s_median": median(rates),
        "scenarios_per_s_all": rates,
        "scenarios_per_cpu_s_median": median(cpu_rates) if workers == 1 else None,
        "warm_up_s": warm.wall_s,
        **machine(),
    }
