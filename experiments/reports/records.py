"""What the tables read: cells, their stages' states, and a reader for the stages' outputs.

`sweeps.results` builds a `Study` from sweep directories (sweeps.ledger's layout); the tables and
figures see only these types, so the report logic does not depend on the sweep layout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import pandas as pd

from experiments.pipeline.vocabulary import StageStatus


@dataclass(frozen=True)
class StageRecord:
    """One stage of a plan and whether it finished; `detail` says why not, `log` where to look."""

    name: str
    key: str
    kind: str
    state: StageStatus
    detail: str = ""
    log: str | None = None
    revision: str | None = None

    @property
    def done(self) -> bool:
        return self.state == "done"

    def describe(self) -> str:
        """e.g. `eval/self-play (stage 3f2a..., eval) failed: boom; log: /x/log.txt`."""
        text = f"{self.name} (stage {self.key}, {self.kind}) {self.state}"
        if self.detail:
            text += f": {self.detail}"
        if self.log:
            text += f"; log: {self.log}"
        return text


@dataclass(frozen=True)
class CellRecord:
    """A cell of a grid: its parameters, the scale it ran at and its stages by role name."""

    name: str
    grid: str
    params: dict
    scale: str
    stages: dict[str, StageRecord]

    def stage(self, name: str) -> StageRecord | None:
        return self.stages.get(name)


@dataclass(frozen=True)
class AnchorRecord:
    """A BC stage (shared by every cell that uses it) and its closed-loop evaluations by mode."""

    stage: StageRecord
    minutes: float | None
    cells: tuple[str, ...]
    evals: dict[str, StageRecord] = field(default_factory=dict)


class RecordReader(Protocol):
    """Reads a finished stage's outputs (only called for stages whose state is done)."""

    def episodes(self, stage: StageRecord) -> pd.DataFrame:
        """The eval stage's episodes.parquet (the format of experiments.evaluation.eval_records)."""

    def metrics(self, stage: StageRecord) -> dict:
        """done.json's `metrics`."""

    def history(self, stage: StageRecord) -> list[dict]:
        """bc: out/history.jsonl; ppo: out/run/history.jsonl (one dict per line)."""

    def realism(self, stage: StageRecord) -> dict | None:
        """A realism stage's payload (the `spiced eval realism --json` shape) or None."""


@dataclass(frozen=True)
class Study:
    """Everything the reports draw on: cells and anchors of one or more sweeps, and how the
    per-agent estimates weigh them (`experiments.evaluation.eval_stats`: agents or scenes)."""

    sources: tuple[str, ...]
    cells: tuple[CellRecord, ...]
    anchors: tuple[AnchorRecord, ...]
    reader: RecordReader
    weighting: str = "agents"

    def grid(self, name: str) -> list[CellRecord]:
        return [c for c in self.cells if c.grid == name]

    @property
    def scales(self) -> list[str]:
        return sorted({c.scale for c in self.cells})

    def revisions(self) -> dict[str, int]:
        """Git revision -> number of finished stages that ran at it."""
        counts: dict[str, int] = {}
        stages = {s.key: s for c in self.cells for s in c.stages.values() if s.done}
        for stage in stages.values():
            counts[stage.revision or "unknown"] = counts.get(stage.revision or "unknown", 0) + 1
        return dict(sorted(counts.items()))

    def unfinished(self) -> list[tuple[StageRecord, list[str]]]:
        """Every planned stage that is not done, once per key, with the cells it belongs to."""
        found: dict[str, tuple[StageRecord, list[str]]] = {}
        for cell in self.cells:
            for stage in cell.stages.values():
                if not stage.done:
                    found.setdefault(stage.key, (stage, []))[1].append(cell.name)
        for anchor in self.anchors:
            for stage in anchor.evals.values():
                if not stage.done:
                    found.setdefault(stage.key, (stage, list(anchor.cells)))
        return list(found.values())
