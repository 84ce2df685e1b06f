"""BC trainer: metrics by hand, scenario-level split, learning a learnable mapping, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from experiments.pipeline.specs import BCSpec
from experiments.training.bc import (
    FrozenAnchor,
    evaluate_bc,
    head_metrics,
    split_by_scenario,
    train_bc,
)
from experiments.training.policy import BCNetwork, ObsSlices
from sim.core.observe import LAYOUT
from sim.demos.store import (
    Demonstrations,
    DemosError,
    budget_order,
    read_demos,
    scenarios_for_minutes,
    write_demos,
)
from tests.cli_helpers import assert_clean_error, spiced

SLICES = ObsSlices(ego_dim=11, num_partners=2, partner_dim=7, num_roads=3, road_dim=7)
BINS = (7, 5, 9)


def synthetic_demos(n_scenarios: int = 40, steps: int = 30, seed: int = 0) -> Demonstrations:
    """Actions are a deterministic function of two ego features, so they can be learnt."""
    rng = np.random.default_rng(seed)
    n = n_scenarios * steps
    obs = np.zeros((n, SLICES.obs_dim), np.float32)
    obs[:, :11] = rng.normal(size=(n, 11))
    a0 = np.digitize(obs[:, 0], np.linspace(-1.5, 1.5, BINS[0] - 1))
    a1 = np.full(n, 2)
    a2 = np.digitize(obs[:, 1], np.linspace(-1.5, 1.5, BINS[2] - 1))
    action = np.stack([a0, a1, a2], axis=1).astype(np.int16)
    return Demonstrations(
        obs=obs, action=action, action_continuous=action.astype(np.float32),
        scenario_id=np.repeat([f"s{i}" for i in range(n_scenarios)], steps).astype(object),
        agent=np.zeros(n, np.int32), step=np.tile(np.arange(steps, dtype=np.int32), n_scenarios))


def test_head_metrics_by_hand():
    # head 0 predicts bin 2 (logit 5); targets 2, 4 and 9 -> top-1 1/3, within 5 bins 2/3
    logits = torch.full((3, 10), -5.0)
    logits[:, 2] = 5.0
    targets = torch.tensor([[2], [4], [9]])
    m = head_metrics([logits], targets)
    assert int(m["top1_0"]) == 1 and int(m["within5_0"]) == 2
    logp = torch.log_softmax(logits[0], -1)
    assert float(m["nll_0"]) == pytest.approx(-(logp[2] + 2 * logp[4]).item(), rel=1e-6)


def test_split_is_by_whole_scenario():
    ids = np.repeat(np.array([f"s{i}" for i in range(10)], dtype=object), 5)
    train, val = split_by_scenario(ids, 0.2, seed=1)
    assert len(set(ids[train]) & set(ids[val])) == 0
    assert len(set(ids[val])) == 2 and len(train) + len(val) == len(ids)
    with pytest.raises(DemosError, match="at least 2 scenarios"):
        split_by_scenario(ids[:5], 0.2, seed=1)


def test_training_learns_and_is_deterministic():
    demos = synthetic_demos()
    spec = BCSpec(seed=3, width=32, hidden=64, learning_rate=3e-3, batch_size=256,
                  max_epochs=25, patience=5, device="cpu")
    untrained = evaluate_bc(BCNetwork(SLICES, BINS, 32, 64), torch.from_numpy(demos.obs),
                            torch.from_numpy(demos.action.astype(np.int64)))
    first = train_bc(demos, spec, SLICES, BINS)
    assert first.val_metrics["top1"] > untrained["top1"] + 0.3
    assert first.val_metrics["within5"] > 0.95
    assert first.val_metrics["nll"] < untrained["nll"] / 2
    second = train_bc(demos, spec, SLICES, BINS)
    assert first.history == second.history
    for a, b in zip(first.model.state_dict().values(), second.model.state_dict().values(),
                    strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_bad_demonstrations():
    demos = synthetic_demos(n_scenarios=3, steps=4)
    with pytest.raises(DemosError, match="empty"):
        train_bc(demos.select(np.zeros(0, int)), BCSpec(device="cpu"), SLICES, BINS)
    other = ObsSlices(11, 3, 7, 3, 7)
    with pytest.raises(DemosError, match="layout expects"):
        train_bc(demos, BCSpec(device="cpu"), other, BINS)


def test_budgets_and_nesting():
    assert [scenarios_for_minutes(m) for m in (10, 30, 180, 1800)] == [67, 200, 1200, 12000]
    ids = [f"scene-{i}" for i in range(500)]
    order = budget_order(ids)
    subset_order = budget_order(ids[::2])
    assert [i for i in order if i in set(ids[::2])] == subset_order
    with pytest.raises(DemosError, match="positive"):
        scenarios_for_minutes(0)


def test_demos_round_trip_and_layout_check(tmp_path):
    demos = synthetic_demos(n_scenarios=3, steps=4)
    layout = {"version": 1, "obs_dim": SLICES.obs_dim}
    write_demos(demos, tmp_path / "d", {"obs_layout": layout, "minutes": 0.5})
    back, manifest = read_demos(tmp_path / "d", obs_layout=layout)
    assert manifest["rows"] == 12 and manifest["scenarios"] == 3
    np.testing.assert_array_equal(back.obs, demos.obs)
    np.testing.assert_array_equal(back.action, demos.action)
    assert list(back.scenario_id) == list(demos.scenario_id)
    with pytest.raises(DemosError, match="another observation layout"):
        read_demos(tmp_path / "d", obs_layout={"version": 2, "obs_dim": SLICES.obs_dim})
    with pytest.raises(DemosError, match="already exists"):
        write_demos(demos, tmp_path / "d", {})
    with pytest.raises(DemosError, match="do not exist"):
        read_demos(tmp_path / "nothing")


def test_frozen_anchor_ignores_the_run_conditioning():
    net = BCNetwork(SLICES, BINS, width=16, hidden=32)
    anchor = FrozenAnchor(net, [0, 1], [0.0, -1.0])
    obs = synthetic_demos(n_scenarios=2, steps=3).obs
    a = torch.from_numpy(obs.copy())
    b = a.clone()
    b[:, 0] = 0.075
    b[:, 1] = -5.0
    for x, y in zip(anchor(a), anchor(b), strict=True):
        torch.testing.assert_close(x, y)
    a[:, 0], a[:, 1] = 0.0, -1.0
    for x, y in zip(anchor(b), net(a), strict=True):
        torch.testing.assert_close(x, y)
    assert not any(p.requires_grad for p in anchor.parameters())


def test_a_demonstration_table_missing_a_column_is_one_line(tmp_path):
    """`train bc` on a set whose table lost a column: one line naming it, not a KeyError."""
    import pyarrow.parquet as pq


    demos = synthetic_demos(n_scenarios=3, steps=4)
    write_demos(demos, tmp_path / "d", {"obs_layout": LAYOUT.describe(), "minutes": 0.5})
    table = pq.read_table(tmp_path / "d" / "demos.parquet")
    pq.write_table(table.drop_columns(["obs"]), tmp_path / "d" / "demos.parquet")
    with pytest.raises(DemosError, match="no column obs"):
        read_demos(tmp_path / "d")
    assert_clean_error(spiced("train", "bc", tmp_path / "d", "--out", tmp_path / "a.pt"),
                       "demos.parquet", "no column obs")
    assert not (tmp_path / "a.pt").exists()
