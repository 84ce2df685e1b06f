"""Test-session settings shared by every test module."""

from __future__ import annotations

import json
import os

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


# `make test` runs the suite on both cores with pytest-xdist (`-n 2 --dist loadgroup`). Each test
# module stays on one worker, so its module fixtures are built once; the tests that start from the
# session's finished tiny sweep form one group, so that sweep is built once, and that group goes
# first: it is the longest, and a worker that takes it last would finish long after the other.
SWEEP_GROUP = "finished-sweep"


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            uses_sweep = "finished_sweep" in getattr(item, "fixturenames", ())
            group = SWEEP_GROUP if uses_sweep else item.module.__name__
            item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=lambda item: item.get_closest_marker("xdist_group").args[0] != SWEEP_GROUP)
