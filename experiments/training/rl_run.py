"""One self-play training run from a scenario store: environment, anchor, PPO, outputs.

Outputs in the run directory: `latest.pt` (resumable checkpoint, also the final policy),
`spec.json` (the resolved spec, store and anchor), `history.jsonl` (one JSON object per update,
appended as training goes: global_step, score and outcome rates, KL, entropy, losses,
steps_per_s, ...), `summary.json` (final metrics) and, with MLflow tracking, `tracking.json`
(the run's id, so a resume continues the same MLflow run). JSON files are written atomically.

A resume (`resume=True` with a checkpoint in the directory) checks before writing anything: the
checkpoint must load with `weights_only`, hold no pickle, fit the simulator, and have been
trained with the same spec in every field that changes the mathematics, on the same store and
anchor (`resumed_spec` builds that spec from the stored one and the options a user gave).
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

from experiments.pipeline.checkpoints import CheckpointError, UnreadableCheckpointError
from experiments.pipeline.directories import (
    HISTORY,
    RUN_CHECKPOINT,
    RUN_FILES,
    RUN_SPEC,
    RUN_TRACKING,
    SUMMARY,
)
from experiments.pipeline.scene_sources import either_way_scenes
from experiments.pipeline.specs import (
    CO_PLAYERS_NEED_ANCHOR,
    PPO_PRESETS,
    PPOSpec,
    SpecError,
    build_spec,
    resolved_values,
)
from experiments.pipeline.tracking import Logger, NoOpLogger
from experiments.training.bc import grid_dict, load_anchor
from experiments.training.envs import TrainingEnv
from experiments.training.policy import ObsSlices
from experiments.training.ppo import RunControl, train_ppo
from experiments.training.ppo_state import (
    COMPACTED,
    LEGACY_VALUES,
    check_same_run,
    load_ppo_checkpoint,
)
from sim.core.env import SimSettings
from sim.core.events import EventSettings
from sim.core.observe import LAYOUT
from sim.data.store import ScenarioStore
from sim.files import JsonLines, JsonLinesError, atomic_path


class DamagedRunError(CheckpointError):
    """A run's resumable state cannot be read: its checkpoint, spec.json or history."""


MODE_OF_CO_PLAYERS = {"self-play": "self-play", "human-replay": "human-replay"}


def training_scenarios(store_path, limit: int | None):
    """The first `limit` training scenarios of a store (all when None)."""
    store = ScenarioStore(store_path)
    scenarios = store.read_split("train", limit)
    if not scenarios:
        raise SpecError(f"store {store_path} has no training scenarios")
    return scenarios


def training_scenes(store_path, spec: PPOSpec):
    """The scenes a run trains on: the store's first `train_scenarios` training scenarios, or
    as many either-way scenes made from the training seed (`spec.training_scenes`)."""
    if spec.training_scenes == "either-way":
        return either_way_scenes("train", spec.train_scenarios)
    return training_scenarios(store_path, spec.train_scenarios)


def make_training_env(scenarios, spec: PPOSpec) -> TrainingEnv:
    events = EventSettings(collision_behaviour=spec.collision_behaviour,
                           offroad_behaviour=spec.offroad_behaviour)
    settings = SimSettings(mode=MODE_OF_CO_PLAYERS[spec.co_players], kl_coef=spec.kl_coef,
                           episode_steps=spec.episode_steps, events=events)
    # At most one group per slot: a tiny run asks for fewer agents than phases.
    return TrainingEnv(scenarios, settings, spec.num_agents,
                       min(spec.episode_phases, spec.num_agents),
                       restart_worlds=spec.world_restarts,
                       co_player_share=spec.anchor_co_player_share)


def write_json(path: Path, payload: dict) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(payload, indent=2, default=float))


def _path_text(path) -> str | None:
    return None if path is None else str(Path(path).resolve())


def stored_run(run_dir) -> dict | None:
    """The run's spec.json ({"spec", "store", "anchor"}), or None when there is no checkpoint."""
    run_dir = Path(run_dir)
    if not (run_dir / RUN_CHECKPOINT).exists():
        return None
    try:
        stored = json.loads((run_dir / RUN_SPEC).read_text())
    except (OSError, ValueError) as exc:
        raise SpecError(f"{run_dir} holds a checkpoint but no readable {RUN_SPEC} ({exc})"
                        ) from exc
    # Runs written before paths were resolved stored a missing anchor as the text "None".
    if stored.get("anchor") == "None":
        stored["anchor"] = None
    return stored


def resumed_spec(run_dir, overrides: dict, preset: str | None = None,
                 flags: dict | None = None) -> tuple[PPOSpec, dict]:
    """The spec to resume `run_dir` with: the stored one, with a preset's fields (when one is
    named) and the given `overrides` on top (`flags` as in `build_spec`). Returns (spec,
    stored run). A spec that changes a field other than those that may change is refused here,
    before the store is read, naming the flags (`run_rl` checks the checkpoint again)."""
    stored = stored_run(run_dir)
    if stored is None:
        raise SpecError(f"{run_dir} holds no checkpoint to resume")
    values = LEGACY_VALUES | dict(stored["spec"])
    if preset is not None:
        if preset not in PPO_PRESETS:
            raise SpecError(f"unknown PPO preset {preset!r}; choose one of "
                            f"{', '.join(PPO_PRESETS)}")
        values |= PPO_PRESETS[preset]
    spec = build_spec(PPOSpec, values | overrides, flags)
    check_same_run(run_dir, stored["spec"], spec, flags)
    return spec, stored


def _check_resume(run_dir: Path, spec: PPOSpec, store_path, anchor_path, obs_layout,
                  action_grid, check_paths: bool = True) -> int:
    """All resume checks (see the module docstring); -> the checkpoint's update count.
    Resumable state that cannot be read (checkpoint, spec.json, the history up to the
    checkpoint) raises DamagedRunError. Without `check_paths` the store and anchor may be at
    other paths than the run recorded (a sweep stage's key pins their content)."""
    try:
        stored = stored_run(run_dir)
        ckpt = load_ppo_checkpoint(run_dir / RUN_CHECKPOINT, obs_layout, action_grid)
    except (SpecError, UnreadableCheckpointError) as exc:
        raise DamagedRunError(str(exc)) from exc
    if ckpt.extra.get(COMPACTED):
        raise DamagedRunError(f"{run_dir / RUN_CHECKPOINT} is a finished run's compacted "
                              f"checkpoint (the policy's weights only)")
    check_same_run(run_dir / RUN_CHECKPOINT, ckpt.spec, spec)
    for what, given in (("store", store_path), ("anchor", anchor_path)) if check_paths else ():
        if stored.get(what) is not None and stored[what] != _path_text(given):
            raise CheckpointError(f"cannot resume {run_dir}: it was trained with {what} "
                                  f"{stored[what]}, not {_path_text(given)}")
    update = int(ckpt.extra["update"])
    try:
        missing = missing_history(run_dir / HISTORY, update)
    except JsonLinesError as exc:
        raise DamagedRunError(str(exc)) from exc
    if missing:
        raise DamagedRunError(f"{run_dir / HISTORY} lacks {len(missing)} of the {update} "
                              f"updates the checkpoint holds (first: update {missing[0]})")
    return update


def missing_history(path: Path, updates: int) -> list[int]:
    """Updates 1..`updates` without a row in a history file (a last line cut by a kill after
    the checkpoint is left out: those updates are trained again; other damage raises
    JsonLinesError, see sim.files.JsonLines)."""
    seen: set[int] = set()
    for row in JsonLines.read(path):
        with contextlib.suppress(ValueError, TypeError):
            seen.add(int(row.get("update", 0)))
    return [u for u in range(1, updates + 1) if u not in seen]


def _last_history_row(path: Path) -> dict:
    rows = JsonLines.read(path)
    return rows[-1] if rows else {}


def _kept_summary(run_dir: Path, global_step: int) -> dict | None:
    """The summary a finished run already has, when it is readable and of this run's step."""
    try:
        summary = json.loads((run_dir / SUMMARY).read_text())
    except (OSError, ValueError):
        return None
    if (isinstance(summary, dict) and summary.get("final")
            and summary.get("global_step") == global_step):
        return summary
    return None


class HistoryWriter:
    """Appends one JSON line per update to history.jsonl, flushed at once (a sweep can read the
    curve while the run goes on). On resume, rows after the checkpoint's update are dropped
    first: those updates are trained again. Non-finite numbers are written as null."""

    def __init__(self, path: Path, keep_updates: int | None):
        if keep_updates is None:
            self.lines = JsonLines(path, fresh=True)
        else:
            self.lines = JsonLines(path, keep=lambda row: row.get("update", 0) <= keep_updates)

    def __call__(self, row: dict) -> None:
        self.lines.append({k: (float(v) if math.isfinite(float(v)) else None)
                           for k, v in row.items()})




def run_rl(store_path, run_dir, spec: PPOSpec, anchor_path=None, resume: bool = False,
           logger: Logger | None = None,
           on_update: Callable[[dict], None] | None = None, overwrite: bool = False,
           on_phase: Callable[[str], None] | None = None,
           restart_if_damaged: bool = False, inputs_keyed: bool = False,
           control: RunControl | None = None) -> dict:
    """Train PPO (+ KL to the anchor when given) on a store's training split; return a summary.

    With `resume` and a checkpoint in `run_dir`, continue it (after the checks above); with
    `resume` and none, start fresh (the summary says which); with `overwrite`, a run already in
    `run_dir` is replaced by a fresh one (its files go once the store is read). A Ctrl-C ends
    training after the update in progress with a checkpoint; the summary then has
    `interrupted` true. `on_phase(text)` names each start-up step (reading the store, building
    the environments, the first update, which compiles the simulator's kernels).

    A resume whose state is damaged (see `_check_resume`) is refused, or with
    `restart_if_damaged` started afresh, saying so through `on_phase` and in the summary
    (`restarted_from_scratch`). A resume with nothing left to train keeps the run's
    `summary.json` as it was. `inputs_keyed`: the caller pins the store and anchor by content
    (a sweep stage's key), so a resume accepts them at other paths (a sweep directory moved).
    """
    run_dir = Path(run_dir)
    phase = on_phase or (lambda text: None)
    has_checkpoint = (run_dir / RUN_CHECKPOINT).exists() and not overwrite
    if has_checkpoint and not resume:
        raise SpecError(f"{run_dir} already holds a run (use --resume to continue it)")
    if spec.kl_coef > 0 and anchor_path is None:
        raise SpecError("--kl-coef > 0 needs an anchor checkpoint (--anchor)")
    if spec.anchor_co_player_share > 0 and anchor_path is None:
        raise SpecError(CO_PLAYERS_NEED_ANCHOR)
    anchor = None
    if anchor_path is not None:
        phase("loading the anchor")
        anchor = load_anchor(anchor_path)
    phase("reading the store")
    scenarios = training_scenes(store_path, spec)
    phase(f"building {spec.num_agents:,} agents' environments from {len(scenarios):,} scenarios")
    env = make_training_env(scenarios, spec)
    layout, grid = LAYOUT.describe(), grid_dict(env.env.grid)
    resumed_at, restarted = None, None
    if has_checkpoint:
        try:
            resumed_at = _check_resume(run_dir, spec, store_path, anchor_path, layout, grid,
                                       check_paths=not inputs_keyed)
        except DamagedRunError as exc:
            if not restart_if_damaged:
                raise DamagedRunError(f"cannot resume {run_dir}: {exc} (start afresh with "
                                      f"--overwrite)") from exc
            restarted, overwrite = str(exc), True
            phase(f"restarting from scratch: the run's resumable state is damaged: {exc}")
    logger = logger or NoOpLogger()
    if resumed_at is None:
        logger.log_params(run_params(spec, store_path, anchor_path, run_dir))
    else:
        logger.set_tags({"resumed_at_update": str(resumed_at)})
    with _removed_unless_resumable(run_dir):
        if overwrite:
            for name in RUN_FILES:
                (run_dir / name).unlink(missing_ok=True)
        write_json(run_dir / RUN_SPEC, {"spec": spec.model_dump(mode="json"),
                                           "store": _path_text(store_path),
                                           "anchor": _path_text(anchor_path)})
        if getattr(logger, "run_id", None):
            write_json(run_dir / RUN_TRACKING, {"tracking_uri": logger.tracking_uri,
                                            "run_id": logger.run_id})
        history = HistoryWriter(run_dir / HISTORY, resumed_at)

        def each_update(row: dict) -> None:
            history(row)
            if on_update:
                on_update(row)

        phase("first update (the simulator's kernels compile on first use)")
        result = train_ppo(env, spec, ObsSlices.from_layout(LAYOUT), env.env.grid.bins,
                           run_dir=run_dir, anchor=anchor, resume=resumed_at is not None,
                           logger=logger, on_update=each_update, obs_layout=layout,
                           action_grid=grid, control=control)
        kept = _kept_summary(run_dir, result.global_step) if not result.history else None
        if kept is not None:  # resumed with nothing left to train: the run's summary stands
            return kept
        last = result.history[-1] if result.history else _last_history_row(run_dir / HISTORY)
        summary = {"run_dir": str(run_dir), "updates": result.updates,
                   "global_step": result.global_step, "requested_steps": spec.total_steps,
                   "resumed_from_update": resumed_at, "interrupted": result.interrupted,
                   "final": last}
        if restarted:
            summary["restarted_from_scratch"] = restarted
        write_json(run_dir / SUMMARY, summary)
        for name in (RUN_CHECKPOINT, RUN_SPEC, SUMMARY, HISTORY):
            if (run_dir / name).exists():
                logger.log_artifact(run_dir / name)
        return summary


@contextlib.contextmanager
def _removed_unless_resumable(run_dir: Path) -> Iterator[None]:
    """Make `run_dir`; a failure within (a full disk at its first write) removes it again when
    this made it and it holds no checkpoint to resume, so a retry starts clean."""
    made = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        yield
    except BaseException:
        if made and not (run_dir / RUN_CHECKPOINT).exists():
            shutil.rmtree(run_dir, ignore_errors=True)
        raise


def run_params(spec: PPOSpec, store_path, anchor_path, run_dir) -> dict:
    """What a tracked run logs as parameters: the resolved spec (the device and thread count
    it runs with) and the absolute paths of its inputs and output."""
    return {"ppo": resolved_values(spec), "store": _path_text(store_path),
            "anchor": _path_text(anchor_path) or "none", "out": _path_text(run_dir)}
