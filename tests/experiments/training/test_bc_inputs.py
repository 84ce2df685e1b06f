"""BC refuses demonstrations it cannot learn from, in one line naming the table, before it
trains or writes: an action index outside the grid (an IndexError in the loss otherwise), no
rows (a ValueError), a NaN or infinite observation (it trained to "NLL nan", wrote the
checkpoint and exited 0). A run whose loss goes NaN writes no checkpoint either."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.pipeline.specs import BCSpec
from experiments.training import bc
from experiments.training.bc import fit_anchor, grid_dict
from experiments.training.policy import ObsSlices
from sim.core.dynamics import default_grid
from sim.core.observe import LAYOUT
from sim.demos.store import Demonstrations, DemosError, write_demos
from sim.errors import SpicedError
from tests.cli_helpers import assert_clean_error, spiced, tree_digest

GRID = default_grid("delta_local")
SPEC = BCSpec(width=8, hidden=16, max_epochs=1, batch_size=64, device="cpu")


def _demos(n_scenarios: int = 4, steps: int = 5) -> Demonstrations:
    rng = np.random.default_rng(0)
    n = n_scenarios * steps
    dim = ObsSlices.from_layout(LAYOUT).obs_dim
    action = np.stack([rng.integers(0, b, n) for b in GRID.bins], axis=1).astype(np.int16)
    return Demonstrations(
        obs=rng.normal(size=(n, dim)).astype(np.float32), action=action,
        action_continuous=action.astype(np.float32),
        scenario_id=np.repeat([f"s{i}" for i in range(n_scenarios)], steps).astype(object),
        agent=np.zeros(n, np.int32), step=np.tile(np.arange(steps, dtype=np.int32), n_scenarios))


def _write(demos: Demonstrations, out):
    write_demos(demos, out, {"obs_layout": LAYOUT.describe(), "action_grid": grid_dict(GRID),
                             "minutes": 0.1, "conditioning": {}})
    return out


def _damaged(kind: str) -> Demonstrations:
    demos = _demos()
    if kind == "empty":
        return demos.select(np.zeros(0, int))
    if kind in ("action-9999", "action-minus-5"):
        demos.action[3, 1] = 9999 if kind == "action-9999" else -5
    else:
        demos.obs[7, 2] = np.nan if kind == "obs-nan" else np.inf
    return demos


KINDS = {"action-9999": "action index 9999", "action-minus-5": "action index -5",
         "empty": "empty", "obs-nan": "NaN or infinite observation",
         "obs-inf": "NaN or infinite observation"}


@pytest.mark.parametrize("kind", list(KINDS))
def test_bad_demonstrations_are_refused_naming_the_table(tmp_path, kind):
    demos_dir = _write(_damaged(kind), tmp_path / "d")
    with pytest.raises(DemosError, match=KINDS[kind]) as caught:
        fit_anchor(demos_dir, tmp_path / "a.pt", SPEC)
    assert str(demos_dir / "demos.parquet") in str(caught.value)
    assert "\n" not in str(caught.value)
    assert not (tmp_path / "a.pt").exists()


def test_good_demonstrations_pass_the_check(tmp_path):
    summary = fit_anchor(_write(_demos(), tmp_path / "d"), tmp_path / "a.pt", SPEC)
    assert summary["rows"] == 20 and (tmp_path / "a.pt").is_file()


def test_a_diverged_fit_writes_no_checkpoint(tmp_path, monkeypatch):
    """No epoch beat an infinite validation NLL (it was NaN): the untrained start is not
    saved as an anchor."""
    real = bc.train_bc

    def diverged(*args, **kwargs):
        result = real(*args, **kwargs)
        result.best_epoch = 0
        result.history[0]["val_nll"] = float("nan")
        return result

    monkeypatch.setattr(bc, "train_bc", diverged)
    with pytest.raises(SpicedError, match="diverged"):
        fit_anchor(_write(_demos(), tmp_path / "d"), tmp_path / "a.pt", SPEC)
    assert not (tmp_path / "a.pt").exists()


@pytest.mark.parametrize("kind", ["action-9999", "obs-nan"])
def test_train_bc_refuses_them_in_one_line(tmp_path, kind):
    demos_dir = _write(_damaged(kind), tmp_path / "d")
    before = tree_digest(tmp_path)
    proc = spiced("train", "bc", demos_dir, "--out", tmp_path / "a.pt", "--max-epochs", "1",
                  timeout_s=180)
    assert_clean_error(proc, "demos.parquet", KINDS[kind])
    assert tree_digest(tmp_path) == before
