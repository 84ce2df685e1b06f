"""Per-episode evaluation records and their files: `episodes.parquet` and `summary.json`.

One record per (scenario, rollout, policy-driven agent) episode, with the columns of contract A
(the format below): ids, the mode and seed, every reported metric (NaN where it is not defined
for the agent), the mean KL to the anchor over the agent's visited states (NaN without an
anchor) and the delta-v of each of the agent's at-fault collision events (`sim.core.severity`).
The summary is computed from the records alone (`summarise_records`), so a reader of the
Parquet file can rebuild it.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from experiments.evaluation.eval_stats import DEFAULT_WEIGHTING, Weighting, summarise
from experiments.pipeline.directories import EPISODES, SUMMARY
from sim.core.metrics import Rollout, episode_metrics
from sim.core.severity import at_fault_delta_v_events, severity_summary
from sim.errors import SpicedError
from sim.files import atomic_path, made_directory

REPORTED = ("score", "goal_reached", "safe_task_completion", "collision", "at_fault_collision",
            "offroad", "route_progress", "ade", "lateral_deviation", "longitudinal_deviation",
            "episode_length")
# Every reported metric but safe_task_completion comes from sim.core.metrics.
SIM_METRICS = tuple(name for name in REPORTED if name != "safe_task_completion")
ID_COLUMNS = {"scenario_id": object, "rollout": np.int32, "agent": np.int32, "is_sdc": np.bool_,
              "agent_type": np.int8, "mode": object, "seed": np.int64}
FLOAT_COLUMNS = (*REPORTED, "kl_to_anchor")


@dataclass
class EpisodeRecords:
    """Columns [R] of R episode records plus each record's at-fault delta-v events (m/s)."""

    columns: dict[str, np.ndarray]
    at_fault_delta_v_mps: list[np.ndarray]

    @property
    def rows(self) -> int:
        return len(self.at_fault_delta_v_mps)

    @classmethod
    def concat(cls, parts: Sequence[EpisodeRecords]) -> EpisodeRecords:
        names = list(ID_COLUMNS) + list(FLOAT_COLUMNS)
        if not parts:
            return cls({n: np.zeros(0, ID_COLUMNS.get(n, np.float64)) for n in names}, [])
        columns = {n: np.concatenate([p.columns[n] for p in parts]) for n in names}
        return cls(columns, [v for p in parts for v in p.at_fault_delta_v_mps])


def batch_records(r: Rollout, chosen: np.ndarray, kl_to_anchor: np.ndarray | None, mode: str,
                  seed: int, rollout_index: int) -> EpisodeRecords:
    """Records of the `chosen` agents (bool [N]) of one batched rollout; `kl_to_anchor` [N]
    is each agent's mean KL over its visited states (None: no anchor)."""
    idx = np.flatnonzero(chosen)
    world_start = np.searchsorted(r.world_of, np.arange(len(r.scenario_ids)))
    world = r.world_of[idx]
    columns = {
        "scenario_id": np.array([r.scenario_ids[w] for w in world], object),
        "rollout": np.full(idx.size, rollout_index, np.int32),
        "agent": (idx - world_start[world]).astype(np.int32),
        "is_sdc": r.is_sdc[idx].astype(np.bool_),
        "agent_type": r.agent_type[idx].astype(np.int8),
        "mode": np.full(idx.size, mode, object),
        "seed": np.full(idx.size, seed, np.int64),
    }
    for name, (value, valid) in episode_metrics(r, list(SIM_METRICS)).items():
        columns[name] = np.where(valid[idx], value[idx], np.nan).astype(np.float64)
    # The paper's safe task completion, per agent episode: its mean is the completion rate
    # minus the at-fault collision rate.
    columns["safe_task_completion"] = columns["goal_reached"] - columns["at_fault_collision"]
    kl = np.full(idx.size, np.nan) if kl_to_anchor is None else kl_to_anchor[idx]
    columns["kl_to_anchor"] = np.asarray(kl, np.float64)
    events = at_fault_delta_v_events(r)
    return EpisodeRecords(columns, [events[i] for i in idx])


def summarise_records(records: EpisodeRecords, with_kl: bool,
                      weighting: Weighting = DEFAULT_WEIGHTING) -> dict:
    """{'agents', 'weighting', 'metrics': {name: summary}, 'severity'} from the records
    (clustered by scenario under `weighting`, `experiments.evaluation.eval_stats`).
    `at_fault_delta_v_mps` in metrics is over events (pooled under `agents`)."""
    c = records.columns
    names = list(REPORTED) + (["kl_to_anchor"] if with_kl else [])
    metrics = {name: summarise(c[name], c["scenario_id"], weighting) for name in names}
    counts = np.array([v.size for v in records.at_fault_delta_v_mps], np.int64)
    delta_v = (np.concatenate(records.at_fault_delta_v_mps) if records.rows else np.zeros(0))
    metrics["at_fault_delta_v_mps"] = summarise(delta_v, np.repeat(c["scenario_id"], counts),
                                                weighting)
    return {"agents": records.rows, "weighting": weighting, "metrics": metrics,
            "severity": severity_summary(delta_v)}


def records_table(records: EpisodeRecords):
    """The records as a pyarrow Table with contract A's column types."""
    import pyarrow as pa

    c = records.columns
    types = {"scenario_id": pa.string(), "rollout": pa.int32(), "agent": pa.int32(),
             "is_sdc": pa.bool_(), "agent_type": pa.int8(), "mode": pa.string(),
             "seed": pa.int64()}
    arrays = {n: pa.array(c[n].tolist() if t == pa.string() else c[n], type=t)
              for n, t in types.items()}
    arrays.update({n: pa.array(c[n], type=pa.float64()) for n in FLOAT_COLUMNS})
    arrays["at_fault_delta_v_mps"] = pa.array(
        [v.tolist() for v in records.at_fault_delta_v_mps], type=pa.list_(pa.float64()))
    return pa.table(arrays)


def check_out_dir(out_dir: str | Path) -> Path:
    """Refuse an output directory that is a file or whose parent is missing (before any work)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise SpicedError(f"output {out_dir} exists and is not a directory")
    if not out_dir.parent.exists():
        raise SpicedError(f"directory {out_dir.parent} does not exist")
    return out_dir


def write_records(out_dir: str | Path, records: EpisodeRecords, summary: dict) -> list[Path]:
    """Write episodes.parquet, then summary.json, into `out_dir`, each under a temporary name
    first and renamed into place, so a failure never leaves a partial file."""
    import pyarrow.parquet as pq

    out_dir = check_out_dir(out_dir)
    episodes, summary_path = out_dir / EPISODES, out_dir / SUMMARY
    # Nested so that episodes.parquet is renamed into place first, then summary.json; a
    # failed write (a full disk) leaves no empty folder that a retry would refuse.
    with made_directory(out_dir), atomic_path(summary_path) as tmp_summary, \
            atomic_path(episodes) as tmp_episodes:
        pq.write_table(records_table(records), tmp_episodes, compression="zstd")
        tmp_summary.write_text(json.dumps(summary, indent=2))
    return [episodes, summary_path]
