"""`spiced bench generate`: procedural scenarios per second (medians of repeats)."""

from __future__ import annotations

from sim.bench.harness import Stopwatch, machine, median, tick
from sim.generator import generate_scenarios


def bench_generator(n: int = 200, repeats: int = 5, seed: int = 0, on_progress=None) -> dict:
    """Scenarios/s of `generate_scenarios` in this process (one core), warm-up excluded.
    `on_progress(done, repeats + 1)` is called after the warm-up and after each repeat.

    The warm-up generates a full repeat's worth of scenes so that numba compilation and the
    per-process road-layout cache are built before timing.
    """
    with Stopwatch() as warm:
        list(generate_scenarios(n, seed=seed + 10_000))
    tick(on_progress, 1, repeats + 1)
    rates, cpu_rates = [], []
    for r in range(repeats):
        with Stopwatch() as watch:
            count = sum(1 for _ in generate_scenarios(n, seed=seed + r))
        rates.append(count / watch.wall_s)
        # CPU time of this process: what one core delivers when the machine is shared.
        cpu_rates.append(count / max(watch.cpu_s, 1e-9))
        tick(on_progress, r + 2, repeats + 1)
    return {
        "benchmark": "generate",
        "scenarios_per_repeat": n,
        "repeats": repeats,
        "scenarios_per_s_median": median(rates),
        "scenarios_per_s_all": rates,
        "scenarios_per_cpu_s_median": median(cpu_rates),
        "warm_up_s": warm.wall_s,
        **machine(),
    }
