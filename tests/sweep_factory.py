"""Synthetic sweep directories laid out as sweeps.ledger writes them, for the report tests.

Episode records follow part A exactly (column names and Arrow types); stages get done.json
(with output digests), failed.json or nothing (missing). Keys are digests of the stage's spec.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from sweeps.ledger import output_digests

METRICS = ("score", "goal_reached", "collision", "at_fault_collision", "offroad",
           "route_progress", "ade", "lateral_deviation", "longitudinal_deviation",
           "episode_length", "kl_to_anchor")
SCHEMA = pa.schema([("scenario_id", pa.string()), ("rollout", pa.int32()),
                    ("agent", pa.int32()), ("is_sdc", pa.bool_()), ("agent_type", pa.int8()),
                    ("mode", pa.string()), ("seed", pa.int64()),
                    *[(m, pa.float64()) for m in METRICS],
                    ("at_fault_delta_v_mps", pa.list_(pa.float64()))])
DEFAULTS = {"rollout": 0, "agent": 0, "is_sdc": True, "agent_type": 1, "seed": 0,
            "score": 1.0, "goal_reached": 1.0, "collision": 0.0, "at_fault_collision": 0.0,
            "offroad": 0.0, "route_progress": 1.0, "ade": 0.5, "lateral_deviation": 0.1,
            "longitudinal_deviation": 0.4, "episode_length": 90.0, "kl_to_anchor": float("nan"),
            "at_fault_delta_v_mps": []}


def episodes(mode: str, rows: list[dict]) -> pa.Table:
    """An episodes table: each row dict names scenario_id and the values that differ."""
    full = [{**DEFAULTS, "mode": mode, **row} for row in rows]
    return pa.Table.from_pylist(full, schema=SCHEMA)


def column_rows(scenario_id: str, agents: int = 1, rollouts: int = 1, **columns) -> list[dict]:
    """Rows of one scenario: `columns` give a list of values over (rollout, agent) in order."""
    rows = [{"scenario_id": scenario_id, "rollout": r, "agent": a, "is_sdc": a == 0}
            for r in range(rollouts) for a in range(agents)]
    for name, values in columns.items():
        assert len(values) == len(rows), (name, values)
        for row, value in zip(rows, values, strict=True):
            row[name] = value
    return rows


class SweepWriter:
    """Builds a sweep directory: stages first, then cells naming them, then `write_plan`."""

    def __init__(self, root: Path, grids=("human-data-scaling",), scale: str = "smoke"):
        self.root = Path(root)
        self.plan = {"format": 1, "grids": list(grids), "scale": scale,
                     "store": "/synthetic/store", "store_digest": "0" * 16,
                     "cells": [], "stages": {}}

    def stage(self, kind: str, spec: dict, inputs: dict | None = None) -> str:
        blob = json.dumps([kind, spec, inputs or {}], sort_keys=True).encode()
        key = hashlib.sha256(blob).hexdigest()[:16]
        self.plan["stages"][key] = {"kind": kind, "spec": spec, "inputs": inputs or {}}
        (self.root / "stages" / key / "out").mkdir(parents=True, exist_ok=True)
        return key

    def out(self, key: str) -> Path:
        return self.root / "stages" / key / "out"

    def done(self, key: str, metrics: dict | None = None) -> None:
        stage_dir = self.root / "stages" / key
        outputs = output_digests(stage_dir / "out")  # as the ledger writes them
        (stage_dir / "log.txt").write_text("ok\n")
        payload = {"key": key, "kind": self.plan["stages"][key]["kind"], "outputs": outputs,
                   "metrics": metrics or {}, "git_revision": "synthetic", "versions": {},
                   "duration_s": 1.0, "finished_at": "2026-01-01T00:00:00Z"}
        (stage_dir / "done.json").write_text(json.dumps(payload))

    def fail(self, key: str, error: str = "RuntimeError: boom") -> None:
        stage_dir = self.root / "stages" / key
        (stage_dir / "log.txt").write_text(f"Traceback ...\n{error}\n")
        (stage_dir / "failed.json").write_text(json.dumps(
            {"key": key, "kind": self.plan["stages"][key]["kind"], "error": error,
             "log": str(stage_dir / "log.txt")}))

    def eval_done(self, key: str, table: pa.Table, skipped_without_sdc: int = 0,
                  extra_metrics: dict | None = None) -> None:
        out = self.out(key) / "eval"
        out.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, out / "episodes.parquet")
        mode = table.column("mode")[0].as_py() if table.num_rows else "self-play"
        (out / "summary.json").write_text(json.dumps({"mode": mode, "split": "test",
                                                      "metrics": {}}))
        self.done(key, {"agents": table.num_rows, "skipped_without_sdc": skipped_without_sdc,
                        **(extra_metrics or {})})

    def history_done(self, key: str, relpath: str, rows: list[dict],
                     metrics: dict | None = None) -> None:
        path = self.out(key) / relpath
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(json.dumps(r) + "\n" for r in rows))
        self.done(key, metrics)

    def cell(self, name: str, grid: str, params: dict, stages: dict[str, str]) -> None:
        full = {"anchor_minutes": None, "kl_coef": 0.0, "seed": 0, "train_scenarios": None,
                "co_players": "self-play", **params}
        self.plan["cells"].append({"name": name, "grid": grid, "params": full,
                                   "stages": stages})

    def write_plan(self) -> Path:
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.root / "sweep.json.tmp"
        tmp.write_text(json.dumps(self.plan, indent=1))
        os.replace(tmp, self.root / "sweep.json")
        return self.root


def bc_history(epochs: int = 3) -> list[dict]:
    return [{"epoch": e, "train_loss": 3.0 / e, "val_loss": 3.2 / e,
             **{f"val_top1_{h}": 0.2 + 0.1 * e + 0.01 * h for h in range(3)},
             **{f"val_within5_{h}": 0.5 + 0.1 * e + 0.01 * h for h in range(3)}}
            for e in range(1, epochs + 1)]


def ppo_history(updates: int = 4, score0: float = 0.1, kl: bool = True) -> list[dict]:
    return [{"update": u, "global_step": 1000 * u, "score": score0 + 0.1 * u,
             **({"kl": 0.5 / u} if kl else {})} for u in range(1, updates + 1)]


def fit_summary(within5: float, top1: float = 0.4) -> dict:
    """The BC stage's done.json metrics: experiments.training.bc.fit_anchor's summary shape."""
    val = {**{f"top1_{h}": top1 + 0.01 * h for h in range(3)},
           **{f"within5_{h}": within5 + 0.01 * h for h in range(3)}}
    val |= {"top1": top1 + 0.01, "within5": within5 + 0.01, "nll": 4.0}
    return {"rows": 900, "scenarios": 10, "best_epoch": 3, "epochs_run": 3, "val": val}


# The tiny human-data sweep whose tables tests/experiments/reports/test_reports.py works out by
# hand: two test scenarios; self-play has two agents per scenario, human-replay the SDC over two
# rollouts.
TINY = {
    "anchored": {
        "self-play": {"s0": {"collision": [1, 0], "offroad": [0, 0], "route_progress": [.8, .6]},
                      "s1": {"collision": [0, 0], "offroad": [0, 1], "route_progress": [1, 1]}},
        "human-replay": {
            "s0": {"score": [1, 1], "collision": [0, 0], "at_fault_collision": [0, 0],
                   "route_progress": [1, 1]},
            "s1": {"score": [1, 0], "collision": [0, 1], "at_fault_collision": [0, 1],
                   "route_progress": [1, .5], "at_fault_delta_v_mps": [[], [3.0]]}},
    },
    "baseline": {
        "self-play": {"s0": {"collision": [1, 1], "route_progress": [.5, .5]},
                      "s1": {"collision": [1, 0], "route_progress": [.5, .5]}},
        "human-replay": {
            "s0": {"score": [0, 0], "collision": [1, 1], "at_fault_collision": [1, 0],
                   "route_progress": [.5, .5], "at_fault_delta_v_mps": [[0.3, 10.0], []]},
            "s1": {"score": [1, 1], "collision": [0, 0], "at_fault_collision": [0, 0],
                   "route_progress": [1, 1]}},
    },
}
ANCHORED = "human-data/anchor=30m/kl=0.075/seed=0"
BASELINE = "human-data/kl=0/seed=0"


def tiny_episodes(which: str, mode: str) -> pa.Table:
    rows = []
    for scenario_id, columns in TINY[which][mode].items():
        if mode == "self-play":
            rows += column_rows(scenario_id, agents=2, **columns)
        else:
            rows += column_rows(scenario_id, rollouts=2, **columns)
    return episodes(mode, rows)


def _evals(w: SweepWriter, ppo: str, which: str, seed: int, states: dict) -> dict[str, str]:
    stages = {}
    for mode in ("self-play", "human-replay", "idm"):
        key = w.stage("eval", {"mode": mode, "split": "test", "rollouts": 2, "seed": seed},
                      {"policy": ppo})
        stages[f"eval/{mode}"] = key
        state = states.get(f"eval/{mode}", "done")
        if state == "done":
            w.eval_done(key, tiny_episodes(which, "human-replay" if mode == "idm" else mode))
        elif state == "failed":
            w.fail(key)
    return stages


def anchored_cell(w: SweepWriter, seed: int = 0, states: dict | None = None) -> None:
    """The 30-minute, lambda 0.075 cell (the anchor is shared by every seed)."""
    demos = w.stage("demos", {"minutes": 30, "split": "train", "agents": "sdc"})
    (w.out(demos) / "demos").mkdir(exist_ok=True)  # done means outputs listed (sweeps.ledger)
    (w.out(demos) / "demos" / "manifest.json").write_text("{}")
    w.done(demos)
    bc = w.stage("bc", {"seed": 0}, {"demos": demos})
    w.history_done(bc, "history.jsonl", bc_history(), fit_summary(0.80))
    ppo = w.stage("ppo", {"kl_coef": 0.075, "seed": seed}, {"anchor": bc})
    w.history_done(ppo, "run/history.jsonl", ppo_history(score0=0.2))
    w.cell(f"human-data/anchor=30m/kl=0.075/seed={seed}", "human-data-scaling",
           {"anchor_minutes": 30, "kl_coef": 0.075, "seed": seed},
           {"demos": demos, "bc": bc, "ppo": ppo, **_evals(w, ppo, "anchored", seed,
                                                            states or {})})


def baseline_cell(w: SweepWriter, seed: int = 0) -> None:
    ppo = w.stage("ppo", {"kl_coef": 0.0, "seed": seed})
    w.history_done(ppo, "run/history.jsonl", ppo_history(score0=0.0, kl=False))
    w.cell(f"human-data/kl=0/seed={seed}", "human-data-scaling", {"kl_coef": 0.0, "seed": seed},
           {"ppo": ppo, **_evals(w, ppo, "baseline", seed, {})})


def write_tiny_sweep(root: Path, second_seed: dict | None = None) -> Path:
    """The tiny sweep; `second_seed` (role -> done|failed|missing) adds seed 1 of the anchored
    cell with those stage states."""
    w = SweepWriter(root)
    anchored_cell(w)
    baseline_cell(w)
    if second_seed is not None:
        anchored_cell(w, seed=1, states=second_seed)
    return w.write_plan()


def write_map_sweep(root: Path) -> Path:
    """Map scaling at 10 and 100 training scenes, lambda 0 (the tiny baseline's and anchored
    cell's records stand in for the two budgets)."""
    w = SweepWriter(root, grids=("map-scaling",))
    for scenes, which in ((10, "baseline"), (100, "anchored")):
        ppo = w.stage("ppo", {"kl_coef": 0.0, "train_scenarios": scenes})
        w.history_done(ppo, "run/history.jsonl", ppo_history(kl=False))
        w.cell(f"map/scenes={scenes}/kl=0/seed=0", "map-scaling",
               {"train_scenarios": scenes}, {"ppo": ppo, **_evals(w, ppo, which, 0, {})})
    return w.write_plan()
