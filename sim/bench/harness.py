"""The benchmark harness every `spiced bench ...` uses: stopwatches, medians, machine facts.

Wall time says what a user waits; CPU time (this process, optionally its finished children)
says what the work costs and, unlike wall time, barely moves when other jobs share the cores.
Every benchmark reports both, as medians over timed repeats after an untimed warm-up, with the
load average and the peak resident memory so a reader can judge the numbers.
"""

from __future__ import annotations

import os
import platform
import resource
import statistics
import time
from collections.abc import Callable, Sequence


def cpu_seconds(children: bool = False) -> float:
    """CPU seconds of this process, all threads (and of its finished children)."""
    if not children:
        return time.process_time()
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


class Stopwatch:
    """Wall and CPU seconds summed over the blocks it times (`with watch: ...`), and wall seconds
    per named phase of a loop timed lap by lap (`start = watch.lap("env_s", start)`)."""

    def __init__(self, children: bool = False) -> None:
        self.children = children
        self.wall_s = 0.0
        self.cpu_s = 0.0
        self.phases: dict[str, float] = {}

    def __enter__(self) -> Stopwatch:
        self._wall, self._cpu = time.perf_counter(), cpu_seconds(self.children)
        return self

    def __exit__(self, *exc) -> None:
        self.wall_s += time.perf_counter() - self._wall
        self.cpu_s += cpu_seconds(self.children) - self._cpu

    def lap(self, phase: str, start: float) -> float:
        """Add the wall seconds since `start` (a `time.perf_counter()` reading) to `phase` and
        return the reading now, the start of the next phase."""
        now = time.perf_counter()
        self.phases[phase] = self.phases.get(phase, 0.0) + now - start
        return now


def tick(on_progress: Callable[[int, int], None] | None, done: int, total: int) -> None:
    """Report progress `done` of `total` to a benchmark's optional callback."""
    if on_progress is not None:
        on_progress(done, total)


def median(values: Sequence[float]) -> float:
    return float(statistics.median(values))


def peak_rss_mib(children: bool = False) -> float:
    """High-water resident memory in MiB (Linux ru_maxrss is in KiB) of this process, or of its
    largest child."""
    who = resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF
    return resource.getrusage(who).ru_maxrss / 1024.0


def machine() -> dict:
    """Python version, machine, CPU count and the 1-minute load average."""
    return {"python": platform.python_version(), "machine": platform.machine(),
            "cpus": os.cpu_count(), "load_average_1min": os.getloadavg()[0]}
