"""`spiced bench digest`: seconds to compute a store's content digest (medians of repeats)."""

from __future__ import annotations

from pathlib import Path

from sim.bench.harness import Stopwatch, machine, median, peak_rss_mib, tick
from sim.data.store import ScenarioStore
from sim.errors import StoreError


def bench_digest(store: str | Path, repeats: int = 3, on_progress=None) -> dict:
    """Wall and CPU seconds of `ScenarioStore.content_digest` over every row group of `store`,
    after an untimed warm-up read (which also brings the files into the page cache, so the
    repeats time decoding and hashing rather than the disk). `on_progress(done, repeats + 1)`
    is called after the warm-up and after each repeat."""
    handle = ScenarioStore(store)
    digest = handle.content_digest()
    tick(on_progress, 1, repeats + 1)
    walls, cpus = [], []
    for r in range(repeats):
        with Stopwatch() as watch:
            again = handle.content_digest()
        if again != digest:
            raise StoreError(f"{store}: the content digest changed between two reads")
        walls.append(watch.wall_s)
        cpus.append(watch.cpu_s)
        tick(on_progress, r + 2, repeats + 1)
    scenarios = len(handle)
    parquet_mib = sum(p.stat().st_size for p in Path(store).glob("*.parquet")) / 2**20
    return {
        "benchmark": "digest",
        "store": str(Path(store).resolve()),
        "scenarios": scenarios,
        "parquet_mib": round(parquet_mib, 1),
        "content_digest": digest,
        "repeats": repeats,
        "seconds_median": median(walls),
        "seconds_all": walls,
        "cpu_seconds_median": median(cpus),
        "scenarios_per_s_median": scenarios / max(median(walls), 1e-9),
        "peak_rss_mib": peak_rss_mib(),
        **machine(),
    }
