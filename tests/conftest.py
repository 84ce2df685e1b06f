"""Test-session settings shared by every test module."""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path

import pytest

# The networks in tests are tiny: one thread per process is faster than two, and far faster
# when the machine's two cores are shared. Subprocesses of CLI tests inherit this too.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")


# A finished tiny sweep on a real local Ray, built once per test session: the sweep tests of
# several modules (tests/sweeps/test_sweeps.py, tests/sweeps/test_sweep_reruns.py) start from copies
# of it.


@pytest.fixture(scope="session")
def sweep_inputs(tmp_path_factory):
    from sim.data.store import write_store
    from tests.sweeps.test_sweeps import TINY_SCALE, _scenes_with_crossings

    root = tmp_path_factory.mktemp("sweeps")
    fractions = (0.67, 0.0, 0.33)
    store = root / "store"
    write_store(_scenes_with_crossings(fractions), store, fractions=fractions)
    scale = root / "tiny.toml"
    scale.write_text(TINY_SCALE)
    return store, scale


@pytest.fixture(scope="session")
def finished_sweep(sweep_inputs, tmp_path_factory):
    from tests.sweeps.test_sweeps import _sweep

    store, scale = sweep_inputs
    out = tmp_path_factory.mktemp("finished") / "sweep"
    db = out.parent / "mlflow.db"
    # 20 stages on 2 cores: the timeout is a hang guard (a loaded machine took over 400 s).
    proc = _sweep(store, scale, out, "--tracking-uri", db, timeout_s=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, db, json.loads(proc.stdout)


# `make test` runs the suite on both cores with pytest-xdist (`-n 2 --no-loadscope-reorder`, so
# the units go out in the order below, not by their test counts). Each test module stays on one
# worker, so its module fixtures are built once; the modules that use the session's finished tiny
# sweep form one unit, so that sweep is built once, and that unit goes first (then the modules
# that run sweeps of their own): the longest go first, or a worker that took one last would
# finish long after the other.
SWEEP_GROUP = "finished-sweep"


@functools.cache
def _fixture_use(module: Path) -> int:
    """0: the module uses the finished tiny sweep; 1: it runs sweeps of its own on the sweep
    inputs (long, so early too, or it would be the other worker's tail); 2: neither."""
    text = "" if module.name == "conftest.py" else module.read_text()
    return 0 if "finished_sweep" in text else 1 if "sweep_inputs" in text else 2


def pytest_xdist_make_scheduler(config, log):
    from xdist.scheduler import LoadScopeScheduling

    class ModuleScheduling(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            module = nodeid.split("::", 1)[0]
            return SWEEP_GROUP if _fixture_use(config.rootpath / module) == 0 else module

    return ModuleScheduling(config, log)


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: _fixture_use(Path(item.path)))
