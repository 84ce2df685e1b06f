"""`spiced bench import`: end-to-end import throughput of real scenario files (medians)."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

from sim.bench.harness import Stopwatch, machine, median, peak_rss_mib, tick
from sim.data.importer import DEFAULT_MIN_STEPS, import_scenarios


def bench_import(sources: Sequence[str | Path], *, fmt: str = "auto",
                 min_steps: int = DEFAULT_MIN_STEPS, workers: int = 1, repeats: int = 3,
                 on_progress: Callable[[int, int], None] | None = None) -> dict:
    """End-to-end import throughput (read, check, convert, validate, write the store).

    One untimed warm-up import, then `repeats` timed ones into a temporary folder; rates are
    scenarios written per second of wall time and per CPU-second. Peak memory is the high-water
    resident set of this process and of its largest worker (Linux `ru_maxrss`), which includes
    the interpreter and the loaded libraries. `on_progress(done, repeats + 1)` is called after
    each import (the warm-up first).
    """
    rates, cpu_rates, summary = [], [], None
    with tempfile.TemporaryDirectory(prefix="spiced-bench-import-") as tmp:
        for r in range(repeats + 1):
            out = Path(tmp) / f"run-{r}"
            # CPU of this process and its finished workers.
            with Stopwatch(children=True) as watch:
                summary = import_scenarios(sources, out, fmt=fmt, min_steps=min_steps,
                                           workers=workers)
            if r:
                rates.append(summary.scenarios_written / summary.seconds)
                cpu_rates.append(summary.scenarios_written / watch.cpu_s)
            shutil.rmtree(out)
            tick(on_progress, r + 1, repeats + 1)
    rate = median(rates)
    return {
        "benchmark": "import",
        "sources": [str(s) for s in sources],
        "format": fmt,
        "files": summary.files,
        "scenarios_per_repeat": summary.scenarios_written,
        "skipped_per_repeat": len(summary.problems),
        "workers": workers,
        "repeats": repeats,
        "scenarios_per_s_median": rate,
        "scenarios_per_s_per_worker": rate / workers,
        "scenarios_per_s_all": rates,
        # Scenarios per CPU-second over all processes: the per-core rate, which unlike wall
        # time does not depend on what else the machine is running.
        "scenarios_per_cpu_s_median": median(cpu_rates),
        "peak_rss_mib": peak_rss_mib(),
        "peak_worker_rss_mib": peak_rss_mib(children=True),
        **machine(),
    }
