"""Scenes generated in worker processes, handed back in scene order.

Every scene draws from its own random generator, seeded by (seed, scene index, attempt), and
nothing else in a process (caches, compiled kernels, hash seeds) changes what it builds, so
which process builds which scene changes no scene: a store written with several workers is the
one written with one, byte for byte.

Workers are spawned, not forked: the parent may hold numba, pyarrow or BLAS threads, which a
fork would copy half-locked. A pool can outlive one call (`scene_pool`), so that a benchmark
starts and warms its workers once.
"""

from __future__ import annotations

import multiprocessing
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor

# Scenes per task: enough that a task's hand-over (a pickled batch of scenarios) costs little
# beside building it, few enough that the workers stay evenly busy to the last scene.
CHUNK_SCENES = 4


def scene_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of `workers` spawned processes (shut it down, e.g. `with scene_pool(2) as pool`)."""
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))


def chunks(n: int, size: int = CHUNK_SCENES) -> list[range]:
    """Scene indices 0..n-1 in consecutive runs of at most `size`."""
    return [range(i, min(i + size, n)) for i in range(0, n, size)]


def ordered_map(fn: Callable[[range], Sequence], tasks: Sequence[range],
                pool: Executor, in_flight: int) -> Iterator:
    """The items of fn(task) for every task, in task order, with at most `in_flight` tasks
    submitted and not yet handed back (so a long run holds few finished scenes in memory)."""
    pending: deque = deque()
    for task in tasks:
        pending.append(pool.submit(fn, task))
        if len(pending) >= in_flight:
            yield from pending.popleft().result()
    while pending:
        yield from pending.popleft().result()
