"""Human-demonstration sets on disk: Parquet rows of (observation, action) plus a JSON manifest.

A demonstration set is a directory:
    demos.parquet   one row per (scenario, agent, step): scenario_id, agent, step,
                    obs (fixed-size float32 list of the layout's obs_dim),
                    action (int16 bin index per action axis), action_continuous (float32 per axis)
    manifest.json   format version, budget, minutes covered, source store, observation layout,
                    action grid, counts

Budgets are minutes of human driving; one scenario gives one ~9 s SDC trajectory, so
`scenarios_for_minutes(30) == 200` (DESIGN section 5). The scenarios of a budget are the first
ones in a stable, store-independent order (`budget_order`), so smaller budgets nest in larger ones.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sim.data.store import replace_directory
from sim.errors import SpicedError

FORMAT_VERSION = 1
SECONDS_PER_SCENARIO = 9.0
DATA_FILE = "demos.parquet"
MANIFEST = "manifest.json"


class DemosError(SpicedError):
    """A demonstration set is missing, malformed, or does not fit the simulator."""


def scenarios_for_minutes(minutes: float) -> int:
    """Scenarios (one SDC trajectory of ~9 s each) in a budget of human driving minutes."""
    if not minutes > 0:
        raise DemosError(f"a budget must be a positive number of minutes, got {minutes}")
    return max(1, math.ceil(round(minutes * 60.0 / SECONDS_PER_SCENARIO, 6)))


def budget_order(scenario_ids: Sequence[str]) -> list[str]:
    """Ids in a stable order that does not depend on which other ids are present (nesting)."""
    def key(sid: str) -> bytes:
        return hashlib.blake2b(f"budget:{sid}".encode(), digest_size=8).digest()

    return sorted(scenario_ids, key=key)


@dataclass(frozen=True)
class Demonstrations:
    """Rows of human demonstrations, N rows, D = obs_dim, H = action axes.

    obs                float32 [N, D]  the simulator's observation of the demonstrator
    action             int16   [N, H]  bin index per action axis
    action_continuous  float32 [N, H]  clipped continuous action (m, m, rad)
    scenario_id        object  [N]     scenario of each row
    agent              int32   [N]     agent index within the scenario
    step               int32   [N]     step t of the transition t -> t+1
    """

    obs: np.ndarray
    action: np.ndarray
    action_continuous: np.ndarray
    scenario_id: np.ndarray
    agent: np.ndarray
    step: np.ndarray

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    def select(self, rows: np.ndarray) -> Demonstrations:
        return Demonstrations(self.obs[rows], self.action[rows], self.action_continuous[rows],
                              self.scenario_id[rows], self.agent[rows], self.step[rows])


def write_demos(demos: Demonstrations, out: str | Path, manifest: Mapping,
                overwrite: bool = False) -> dict:
    """Write a demonstration set atomically (temporary directory, then rename)."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise DemosError(f"{out} already exists (use --overwrite to replace it)")
    if not out.parent.exists():
        raise DemosError(f"parent directory {out.parent} does not exist")
    _refuse_replacing_other(out)
    tmp = out.parent / f".{out.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        pq.write_table(_table(demos), tmp / DATA_FILE, compression="zstd",
                       write_page_checksum=True)
        full = {"format": "spiced-demonstrations", "format_version": FORMAT_VERSION,
                "rows": len(demos), "scenarios": int(len(np.unique(demos.scenario_id))),
                **dict(manifest)}
        (tmp / MANIFEST).write_text(json.dumps(full, indent=1))
        replace_directory(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return full


def _refuse_replacing_other(out: Path) -> None:
    """--overwrite replaces a demonstration set (its manifest says so) or an empty folder,
    never another file or tree that happens to be at `out`."""
    if not out.exists():
        return
    if out.is_dir() and not any(out.iterdir()):
        return
    try:
        ours = json.loads((out / MANIFEST).read_text()).get("format") == "spiced-demonstrations"
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        ours = False
    if not ours:
        raise DemosError(f"{out} is not a demonstration set (no spiced {MANIFEST}); refusing "
                         f"to replace it")


def _table(d: Demonstrations) -> pa.Table:
    n, dim = d.obs.shape
    axes = d.action.shape[1]
    return pa.table({
        "scenario_id": pa.array(d.scenario_id.astype(str)),
        "agent": pa.array(d.agent.astype(np.int32)),
        "step": pa.array(d.step.astype(np.int32)),
        "obs": pa.FixedSizeListArray.from_arrays(
            pa.array(d.obs.astype(np.float32).reshape(-1)), dim),
        "action": pa.FixedSizeListArray.from_arrays(
            pa.array(d.action.astype(np.int16).reshape(-1)), axes),
        "action_continuous": pa.FixedSizeListArray.from_arrays(
            pa.array(d.action_continuous.astype(np.float32).reshape(-1)), axes),
    })


def read_manifest(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_dir():
        raise DemosError(f"demonstrations {path} do not exist (expected a directory)")
    try:
        manifest = json.loads((path / MANIFEST).read_text())
    except FileNotFoundError as exc:
        raise DemosError(f"{path} is not a demonstration set (no {MANIFEST})") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DemosError(f"corrupted manifest {path / MANIFEST}: {exc}") from exc
    if not isinstance(manifest, dict) or manifest.get("format") != "spiced-demonstrations":
        raise DemosError(f"{path / MANIFEST} is not a spiced demonstrations manifest")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise DemosError(f"{path}: demonstrations format {manifest.get('format_version')!r} is "
                         f"not supported (this spiced reads {FORMAT_VERSION})")
    return manifest


FIXED_COLUMNS = ("obs", "action", "action_continuous")  # fixed-size lists, one per row
PLAIN_COLUMNS = ("scenario_id", "agent", "step")


def _check_columns(path: Path, table: pa.Table) -> None:
    """Every column `_table` writes, the list ones as fixed-size lists: else one line."""
    names = set(table.column_names)
    missing = [c for c in (*PLAIN_COLUMNS, *FIXED_COLUMNS) if c not in names]
    if missing:
        raise DemosError(f"{path} is not a demonstration table: it has no column "
                         f"{', '.join(missing)} (extract the demonstrations again)")
    wrong = [c for c in FIXED_COLUMNS
             if not pa.types.is_fixed_size_list(table.schema.field(c).type)]
    if wrong:
        raise DemosError(f"{path}: column {', '.join(wrong)} is not a fixed-size list "
                         f"(extract the demonstrations again)")


def read_demos(path: str | Path, obs_layout: Mapping | None = None) -> tuple[Demonstrations, dict]:
    """Read a demonstration set; refuse one made with another observation layout."""
    path = Path(path)
    manifest = read_manifest(path)
    if obs_layout is not None and dict(manifest.get("obs_layout", {})) != dict(obs_layout):
        raise DemosError(f"{path} was extracted with another observation layout "
                         f"(version {manifest.get('obs_layout', {}).get('version')!r}); "
                         f"extract the demonstrations again")
    try:
        # Page CRCs (where the file has them): a flipped byte fails here, not in training.
        table = pq.read_table(path / DATA_FILE, page_checksum_verification=True)
    except (OSError, pa.ArrowException) as exc:
        raise DemosError(f"cannot read {path / DATA_FILE}: {' '.join(str(exc).split())}") from exc
    _check_columns(path / DATA_FILE, table)
    n = table.num_rows
    if n == 0:  # the columns' shapes cannot be read off no rows
        raise DemosError(f"{path / DATA_FILE}: the demonstration table is empty (no rows)")

    def fixed(name: str, dtype) -> np.ndarray:
        col = table.column(name).combine_chunks()
        return col.values.to_numpy(zero_copy_only=False).astype(dtype).reshape(n, -1)

    demos = Demonstrations(
        obs=fixed("obs", np.float32), action=fixed("action", np.int16),
        action_continuous=fixed("action_continuous", np.float32),
        scenario_id=np.asarray(table.column("scenario_id").to_pylist(), dtype=object),
        agent=table.column("agent").to_numpy().astype(np.int32),
        step=table.column("step").to_numpy().astype(np.int32),
    )
    return demos, manifest
