"""The paper's table layouts over a `Study`: which rows, which columns, which roles they read.

Rows pool the cells of one grid that differ only by seed. Modes are the evaluation roles of
the sweep layout (sweeps.paper: `eval/self-play`, `eval/human-replay`, `eval/idm`).
"""

from __future__ import annotations

from functools import partial

from experiments.evaluation.eval_stats import WEIGHTING_TEXT
from experiments.reports import paper_numbers as paper
from experiments.reports.paper_rows import with_paper
from experiments.reports.records import CellRecord, Study
from experiments.reports.runs import across_runs, across_values
from experiments.reports.stats import Estimate, clustered_mean, paired_gap, severity
from experiments.reports.tables import (
    Column,
    ColumnSpec,
    Row,
    Table,
    Value,
    count_span,
    metric_rows,
    role_records,
    sample_note,
    sample_text,
    seed_groups,
)
from experiments.reports.training import Plateau, gain_windows, plateau

SP, HR, IDM = "eval/self-play", "eval/human-replay", "eval/idm"
INTERACTIVE = "eval/human-replay/interactive"
IDM_INTERACTIVE = "eval/idm/interactive"
REALISM = "eval/realism"
HEAD_NAMES = ("dx", "dy", "dpsi")
MAP_GRIDS = ("map-scaling", "map-pilot")  # grids whose cells differ by training scenes


def minutes_label(minutes: float) -> str:
    """10 -> `10 min`, 180 -> `3 h`, 1800 -> `30 h`."""
    if minutes >= 60 and minutes % 60 == 0:
        return f"{minutes / 60:g} h"
    return f"{minutes:g} min"


def anchor_label(params: dict) -> str:
    minutes, kl = params.get("anchor_minutes"), params.get("kl_coef") or 0.0
    if minutes is None:
        return f"λ={kl:g} (no anchor)"
    return f"{minutes_label(float(minutes))} · λ={kl:g}"


def cell_label(cell: CellRecord) -> str:
    """The cell's parameters other than the seed, as the tables print them."""
    p = cell.params
    parts = []
    if p.get("train_scenarios") is not None and cell.grid in MAP_GRIDS:
        parts.append(f"{p['train_scenarios']} scenes")
    if cell.grid == "single-vs-multi":
        parts.append("single-agent (vs logs)" if p.get("co_players") == "human-replay"
                     else "multi-agent (self-play)")
    if p.get("scene_sampler") is not None:
        parts.append(f"{p['scene_sampler']} sampler")
    parts.append(anchor_label(p))
    return " · ".join(parts)


def cell_order(cell: CellRecord) -> tuple:
    p = cell.params
    minutes = p.get("anchor_minutes")
    return (p.get("train_scenarios") or 0, str(p.get("co_players")),
            str(p.get("scene_sampler")), minutes is not None,
            minutes or 0.0, p.get("kl_coef") or 0.0, p.get("seed") or 0)


def grid_groups(cells: list[CellRecord]) -> list[tuple[str, list[CellRecord]]]:
    """Cells of several grids grouped by `grid: label` (cells differing only by seed share one),
    grid by grid in `cell_order`."""
    return seed_groups(cells, lambda c: f"{c.grid}: {cell_label(c)}",
                       lambda c: (c.grid, *cell_order(c)))


def mean_of(name: str):
    return lambda frame, weighting: clustered_mean(frame, name, weighting)


def rate(key: str, header: str, role: str, metric: str, better="low") -> ColumnSpec:
    return ColumnSpec(Column(key, header, "percent", better), (role,), mean_of(metric))


def _table(study: Study, key: str, title: str, grid: str | None, specs, notes=()) -> Table:
    cells = study.grid(grid) if grid else list(study.cells)
    groups = seed_groups(cells, cell_label, cell_order)
    return _grouped(study, key, title, cells, groups, specs, notes)


def _grouped(study: Study, key: str, title: str, cells, groups, specs, notes) -> Table:
    """A table of `groups` (label, cells) with the paper's numbers beside its rows."""
    table = Table(key, title, tuple(s.column for s in specs), metric_rows(study, groups, specs),
                  _with_sample(study, cells, specs, notes))
    return with_paper(table, groups)


def _with_sample(study: Study, cells, specs, notes) -> tuple[str, ...]:
    """The notes led by what each evaluation role of the table rests on."""
    roles = tuple(dict.fromkeys(r for spec in specs for r in spec.roles))
    sample = sample_note(study, cells, roles)
    return (sample, *notes) if sample else tuple(notes)


def _human_data_specs() -> list[ColumnSpec]:
    return [rate("sp_collision", "SP collision (%)", SP, "collision"),
            rate("sp_offroad", "SP off-road (%)", SP, "offroad"),
            rate("sp_progress", "SP route progress (%)", SP, "route_progress", "high"),
            rate("hr_score", "HR score (%)", HR, "score", "high"),
            rate("hr_collision", "HR collision (%)", HR, "collision"),
            rate("hr_at_fault", "HR at-fault (%)", HR, "at_fault_collision"),
            rate("hr_offroad", "HR off-road (%)", HR, "offroad"),
            rate("hr_progress", "HR route progress (%)", HR, "route_progress", "high"),
            *_completion_specs("hr", "HR", HR)]


def _completion_specs(key: str, header: str, role: str) -> list[ColumnSpec]:
    """Completion rate (goal reached) and the paper's safe task completion (completion rate
    minus at-fault collision rate, a fraction) of one role."""
    return [rate(f"{key}_completion", f"{header} completion (%)", role, "goal_reached", "high"),
            ColumnSpec(Column(f"{key}_safe_completion", f"{header} safe task completion", "number",
                              "high"), (role,), mean_of("safe_task_completion"))]


def human_data(study: Study) -> Table:
    return _table(study, "human-data", "Human data: anchor budget vs self-play (SP) and "
                  "human-replay (HR)", "human-data-scaling", _human_data_specs())


def kl_coef(study: Study) -> Table:
    """The human-data columns over the KL coefficient lambda."""
    return _table(study, "kl-coef", "KL coefficient: lambda vs self-play (SP) and human-replay "
                  "(HR)", "kl-coef", _human_data_specs())


def _severity_field(name: str, frame, weighting: str, memo: dict) -> Estimate | None:
    # Events are pooled whatever the weighting of per-agent metrics. One run's summary is
    # computed once for all the columns (memo: id -> (frame, summary), the frame kept alive).
    if id(frame) not in memo:
        memo[id(frame)] = (frame, severity(frame))
    return memo[id(frame)][1][name]


def collision_severity(study: Study) -> Table:
    fields = [("events", "at-fault events", "count", None),
              ("mean_mps", "mean Δv (m/s)", "mps", "low"),
              ("max_mps", "max Δv (m/s)", "mps", "low"),
              ("share_above_1mph", "Δv > 1 mph (%)", "percent", "low"),
              ("share_above_5mph", "Δv > 5 mph (%)", "percent", "low"),
              ("share_above_15mph", "Δv > 15 mph (%)", "percent", "low")]
    cells = study.grid("human-data-scaling")
    role = INTERACTIVE if any(c.stage(INTERACTIVE) for c in cells) else HR
    memo: dict = {}
    specs = [ColumnSpec(Column(k, h, u, b), (role,), partial(_severity_field, k, memo=memo))
             for k, h, u, b in fields]
    where = ("the interactive subset (the paper's)" if role == INTERACTIVE else
             f"all test scenes: no cell has an `{INTERACTIVE}` stage")
    notes = [f"Scenes: {where}.",
             "At-fault collision events of the policy-driven SDC in human-replay, pooled over "
             "events; standard errors clustered by scenario (linearised ratio). Under "
             "evaluation's default (remove at collision) an agent leaves the scene at its first "
             "collision, so each at-fault collision episode gives one event, as in the paper's "
             "count; stages that drove on after collisions (`continue`) may count several.",
             "The paper's event counts are at its sample size (its at-fault rates: 5.0 % "
             "unregularised, 2.8 % regularised); compare the rates and shares, not the counts."]
    return _table(study, "severity", "Collision severity (human-replay)", "human-data-scaling",
                  specs, notes)


def displacement(study: Study) -> Table:
    cells = study.grid("human-data-scaling")
    interactive = any(c.stage(INTERACTIVE) for c in cells)
    role = INTERACTIVE if interactive else HR
    specs = [rate("at_fault", "at-fault (%)", role, "at_fault_collision"),
             ColumnSpec(Column("longitudinal", "longitudinal L2 (m)", "m", "low"), (role,),
                        mean_of("longitudinal_deviation")),
             ColumnSpec(Column("lateral", "lateral L2 (m)", "m", "low"), (role,),
                        mean_of("lateral_deviation")),
             ColumnSpec(Column("ade", "ADE (m)", "m", "low"), (role,), mean_of("ade")),
             ColumnSpec(Column("episode_length", "episode length (steps)", "steps"), (role,),
                        mean_of("episode_length"))]
    where = ("the interactive subset" if interactive else
             f"all test scenes: no cell has an `{INTERACTIVE}` stage, so this is not the "
             "paper's interactive subset")
    return _table(study, "displacement", "Displacement in human-replay", "human-data-scaling",
                  specs, [f"Scenes: {where}.", "Episode length: steps until the episode ended "
                          "for the agent (the paper's, of 150-step episodes, is on all scenes)."])


def _at_fault_gap(self_play, human_replay, weighting: str) -> Estimate | None:
    return paired_gap(self_play, human_replay, "at_fault_collision", weighting)


def map_scaling(study: Study) -> Table:
    specs = [rate("sp_collision", "SP collision (%)", SP, "collision"),
             rate("sp_at_fault", "SP at-fault (%)", SP, "at_fault_collision"),
             rate("hr_at_fault", "HR at-fault (%)", HR, "at_fault_collision"),
             rate("hr_collision", "HR collision (%)", HR, "collision"),
             ColumnSpec(Column("gap", "HR − SP at-fault (pp)", "percent", "low", (-1.0, 1.0)),
                        (SP, HR), _at_fault_gap)]
    notes = ["Gap: human-replay minus self-play at-fault rate over the scenarios both hold "
             "(paired per run: the difference of the two estimates, its s.e. clustered by "
             "scenario), then across runs; in percentage points.",
             "Paper: numbers from its text at 10 and 50k scenes; its unregularised \"at-fault\" "
             "names no mode and is shown as human-replay."]
    return _table(study, "map-scaling", "Map scaling: training scenes vs at-fault collisions",
                  "map-scaling", specs, notes)


def single_vs_multi(study: Study) -> Table:
    specs = [rate("sp_score", "SP score (%)", SP, "score", "high"),
             rate("sp_collision", "SP collision (%)", SP, "collision"),
             rate("sp_at_fault", "SP at-fault (%)", SP, "at_fault_collision"),
             rate("hr_score", "HR score (%)", HR, "score", "high"),
             rate("hr_collision", "HR collision (%)", HR, "collision"),
             rate("hr_at_fault", "HR at-fault (%)", HR, "at_fault_collision"),
             rate("hr_offroad", "HR off-road (%)", HR, "offroad"),
             rate("hr_progress", "HR route progress (%)", HR, "route_progress", "high")]
    return _table(study, "single-vs-multi", "Single- vs multi-agent training", "single-vs-multi",
                  specs)


def idm_mode(study: Study) -> Table:
    specs = [rate("score", "IDM score (%)", IDM, "score", "high"),
             rate("collision", "IDM collision (%)", IDM, "collision"),
             rate("at_fault", "IDM at-fault (%)", IDM, "at_fault_collision"),
             rate("offroad", "IDM off-road (%)", IDM, "offroad"),
             rate("progress", "IDM route progress (%)", IDM, "route_progress", "high"),
             *_completion_specs("idm", "IDM", IDM)]
    cells = [c for c in study.cells if c.stage(IDM)]
    groups = grid_groups(cells)
    return _grouped(study, "idm", "IDM co-players (the SDC is the policy, others follow their "
                    "paths with IDM)", cells, groups, specs, ())


def _head_value(metrics: dict, name: str) -> float | None:
    # The fit summary keeps validation metrics under "val" (experiments.training.bc.fit_anchor); a
    # flat `val_<name>` is accepted too.
    val = metrics.get("val") if isinstance(metrics.get("val"), dict) else {}
    value = val.get(name, metrics.get(f"val_{name}"))
    return None if value is None else float(value)


def anchors(study: Study) -> Table:
    heads = range(len(HEAD_NAMES))
    cols = ([Column(f"top1_{h}", f"top-1 {HEAD_NAMES[h]} (%)", "percent", "high") for h in heads]
            + [Column(f"within5_{h}", f"within-5 {HEAD_NAMES[h]} (%)", "percent", "high")
               for h in heads]
            + [Column("top1", "top-1 mean (%)", "percent", "high"),
               Column("within5", "within-5 mean (%)", "percent", "high"),
               Column("closed_loop_score", "closed-loop HR score (%)", "percent", "high")])
    by_minutes: dict[float | None, list] = {}
    for anchor in study.anchors:
        by_minutes.setdefault(anchor.minutes, []).append(anchor)
    rows = [_anchor_row(study, minutes, group, cols) for minutes, group in by_minutes.items()]
    notes = ["Open-loop metrics on the anchor's validation demonstrations (the BC stage's fit "
             "summary); several anchors of one budget (seeds): the mean over anchors with the "
             "t-interval across them. Closed-loop: an eval stage whose input is the anchor "
             "itself, in human-replay (the paper's: HR score of the SDC). The paper's 0.2 h row "
             "stands beside our 10-minute anchors."]
    if not any(a.evals for a in study.anchors):
        notes.append("No eval stage in these sweeps takes an anchor itself, so the closed-loop "
                     "column is empty.")
    return Table("anchors", "BC anchors: open-loop accuracy per action head, closed-loop score",
                 tuple(cols), tuple(rows), tuple(notes), "paper", "anchors")


def _anchor_row(study: Study, minutes, group, cols) -> Row:
    done = [a for a in group if a.stage.done]
    missing = [f"{', '.join(a.cells[:2])}: {a.stage.describe()}" for a in group
               if not a.stage.done]
    metrics = [study.reader.metrics(a.stage) for a in done]
    values = {}
    for col in cols[:-1]:
        est = across_values([_head_value(m, col.key) for m in metrics])
        values[col.key] = Value(est, bool(missing))
    evals = [a.evals["human-replay"] for a in group if "human-replay" in a.evals]
    finished = [s for s in evals if s.done]
    missing += [s.describe() for s in evals if not s.done]
    score = across_runs([clustered_mean(study.reader.episodes(s), "score", study.weighting)
                         for s in finished])
    values["closed_loop_score"] = Value(score, len(finished) < len(evals))
    label = "—" if minutes is None else minutes_label(float(minutes))
    numbers = paper.ANCHORS.get(float(minutes), {}) if minutes is not None else {}
    shown = {k: v for k, v in numbers.items() if any(c.key == k for c in cols)}
    return Row(label, len(group), values, shown, tuple(missing))


REALISM_FIELDS = (("metametric", "meta-metric"), ("kinematic_metrics", "kinematic"),
                  ("interactive_metrics", "interactive"), ("map_based_metrics", "map"),
                  ("linear_speed_likelihood", "lin. speed"),
                  ("linear_acceleration_likelihood", "lin. accel."),
                  ("angular_speed_likelihood", "ang. speed"),
                  ("angular_acceleration_likelihood", "ang. accel."),
                  ("distance_to_nearest_object_likelihood", "dist. nearest"),
                  ("collision_indication_likelihood", "collision"),
                  ("time_to_collision_likelihood", "TTC"),
                  ("distance_to_road_edge_likelihood", "dist. road edge"),
                  ("offroad_indication_likelihood", "off-road"),
                  ("traffic_light_violation_likelihood", "traffic light"))


def realism(study: Study) -> Table:
    cols = tuple(Column(k, h, "number", "high") for k, h in REALISM_FIELDS)
    cells = [c for c in study.cells if c.stage(REALISM)]
    groups = grid_groups(cells)
    rows = tuple(_realism_row(study, label, group, cols) for label, group in groups)
    notes = ["WOSAC-style realism of the policy's own rollouts; standard errors over scenes. "
             "Protocol: " + _realism_protocols(study, cells) + ".",
             "Sub-metrics: the likelihood of each WOSAC feature (2025 config)."]
    sample = _realism_sample(study, cells)
    if sample:
        notes.insert(0, sample)
    if not cells:
        notes.append(f"No cell of these sweeps has an `{REALISM}` stage (planned before "
                     "realism stages existed), so there is nothing to show.")
    notes.append(f"Paper: meta-score only (SMART-tiny CLSFT {paper.REALISM_SMART:.3f}); its "
                 "text names the kinematic group as the unregularised policy's largest deficit "
                 f"({paper.REALISM_UNREG_KINEMATIC:.2f}), not shown as a column since it does "
                 "not say that this is the group's score.")
    return with_paper(Table("realism", "Realism (meta-metric and its groups)", cols, rows,
                            tuple(notes)), groups)


def _realism_protocols(study: Study, cells: list[CellRecord]) -> str:
    """The protocols the done realism stages ran under (drive-on where a record names none)."""
    found = set()
    for cell in cells:
        stage = cell.stage(REALISM)
        if stage.done:
            found.add((study.reader.realism(stage) or {}).get("protocol", "drive-on"))
    return ", ".join(sorted(found)) or "none finished"


def _realism_sample(study: Study, cells: list[CellRecord]) -> str | None:
    """e.g. `Sample per cell: 10 scenes × 32 rollouts (7 scenes without an SDC or
    tracks_to_predict skipped)`, ranges where the cells differ."""
    payloads = [study.reader.realism(s) for s in {c.stage(REALISM).key: c.stage(REALISM)
                                                  for c in cells}.values() if s.done]
    payloads = [p for p in payloads if p]
    if not payloads:
        return None
    scenes = {len(p.get("scenes") or []) for p in payloads}
    rollouts = {int(p.get("rollouts") or 0) for p in payloads}
    skipped = {int(p.get("skipped_without_targets") or 0) for p in payloads}
    stand_ins = {int(p.get("stand_in_sdc_scenes") or 0) for p in payloads}
    text = sample_text(scenes, rollouts, skipped, "an SDC or tracks_to_predict")
    if max(stand_ins) > 0:
        text += f" ({count_span(stand_ins, 'scene')} on a stand-in ego)"
    return f"Sample per cell: {text}."


def _realism_row(study: Study, label: str, cells: list[CellRecord], cols) -> Row:
    import pandas as pd

    stages = {c.stage(REALISM).key: c.stage(REALISM) for c in cells}
    missing = tuple(f"{c.name}: {c.stage(REALISM).describe()}" for c in cells
                    if not c.stage(REALISM).done)
    frames = []
    for stage in stages.values():
        payload = study.reader.realism(stage) if stage.done else None
        frames.append(pd.DataFrame(list((payload or {}).get("scenes") or [])))
    values = {}
    for col in cols:
        per_run = [_over_scenes(frame, col.key) for frame in frames]
        values[col.key] = Value(across_runs(per_run), bool(missing))
    return Row(label, len({c.params.get("seed") for c in cells}), values, missing=missing)


def _over_scenes(frame, key: str) -> Estimate | None:
    """One realism stage's mean over its scenes with the s.e. over scenes."""
    if frame.empty or key not in frame:
        return None
    per_scene = frame.groupby("scenario_id")[key].mean().dropna()
    if per_scene.empty:
        return None
    values = per_scene.to_numpy()
    se = float(values.std(ddof=1) / values.size**0.5) if values.size > 1 else None
    return Estimate(float(values.mean()), se, int(values.size), int(values.size))


def interactive(study: Study) -> Table:
    """The paper's interactive evaluation: human-replay and IDM on the interactive subset."""
    specs = [rate("hr_score", "HR score (%)", INTERACTIVE, "score", "high"),
             rate("idm_score", "IDM score (%)", IDM_INTERACTIVE, "score", "high"),
             rate("idm_at_fault", "IDM at-fault (%)", IDM_INTERACTIVE, "at_fault_collision"),
             rate("hr_at_fault", "HR at-fault (%)", INTERACTIVE, "at_fault_collision"),
             rate("idm_collision", "IDM collision (%)", IDM_INTERACTIVE, "collision"),
             rate("hr_collision", "HR collision (%)", INTERACTIVE, "collision"),
             *_completion_specs("hr", "HR", INTERACTIVE)]
    cells = [c for c in study.cells if c.stage(INTERACTIVE) or c.stage(IDM_INTERACTIVE)]
    groups = grid_groups(cells)
    notes = ["Paper rows: its map-scaling checkpoints (training scenes × anchor); SMART on the "
             "same subset, HR score: " + ", ".join(f"{d} {v:.3f}" for d, v in
                                                   paper.INTERACTIVE_SMART_HR_SCORE) + "."]
    return _grouped(study, "interactive", "Interactive subset: human-replay (HR) and IDM "
                    "co-players", cells, groups, specs, notes)


EXPERT_ROLES = {"discrete": "eval/expert-discrete", "continuous": "eval/expert-continuous"}


def expert_replay(study: Study) -> Table:
    cols = (Column("route_progress", "route progress (%)", "percent", "high"),
            Column("ade", "ADE (m)", "m", "low"),
            Column("collision", "collision (%)", "percent", "low"),
            Column("offroad", "off-road (%)", "percent", "low"),
            Column("lateral_deviation", "lateral L2 (m)", "m", "low"),
            Column("longitudinal_deviation", "longitudinal L2 (m)", "m", "low"))
    rows, planned = [], False
    for kind, numbers in paper.EXPERT.items():
        role = EXPERT_ROLES[kind]
        cells = [c for c in study.cells if c.stage(role)]
        planned |= bool(cells)
        frame, missing = role_records(study, cells[:1], role) if cells else (None, [])
        values = {c.key: Value(None if frame is None else
                               across_runs([clustered_mean(frame, c.key, study.weighting)]),
                               bool(missing))
                  for c in cols}
        rows.append(Row(f"inferred {kind} actions", 0, values, dict(numbers), tuple(missing)))
    notes = (["Ours: the SDC of each test scene replayed on its inferred actions (a sweep's "
              "`eval/expert-*` stages, one per store)."] if planned else
             ["Ours: not in the sweep records (these sweeps plan no expert-replay stage); "
              "`spiced sim replay STORE --mode expert-discrete|expert-continuous` measures it."])
    sample = _with_sample(study, [c for c in study.cells if any(c.stage(r) for r in
                                                                 EXPERT_ROLES.values())],
                          [ColumnSpec(cols[0], tuple(EXPERT_ROLES.values()), mean_of("ade"))],
                          notes)
    return Table("expert", "Inferred-expert replay (demonstration quality)", cols, tuple(rows),
                 sample, "paper", "")


TRAINING_COLUMNS = (
    Column("steps", "agent steps", "count"),
    Column("final", "final training score (%)", "percent", "high"),
    Column("gain", "last-quarter gain (pp)", "percent", None, (-1.0, 1.0)),
    Column("largest_gain", "largest gain of a run (pp)", "percent", None, (-1.0, 1.0)))


def training(study: Study) -> Table:
    """Per PPO configuration (the cells of one grid that differ only by seed): steps trained,
    final training score and its gain over the last quarter of training (did every seed
    plateau? `experiments.reports.training`)."""
    cells = [c for c in study.cells if c.stage("ppo") is not None]
    groups = grid_groups(cells)
    rows = tuple(_training_row(study, label, group) for label, group in groups)
    (earlier_from, earlier_to), (final_from, _) = gain_windows(1.0)
    notes = (f"Final training score: the episode-weighted training score of the updates in the "
             f"last {1 - final_from:.0%} of a run's steps (from {final_from:.0%} of them on). "
             f"Gain: the final score minus the score of the window a quarter of the run earlier "
             f"({earlier_from:.0%}-{earlier_to:.0%} of the steps); near zero once a run "
             "has plateaued. Largest gain: the run still rising most (the worst seed).",
             "Values: the mean over runs (seeds) with its 95 % t-interval across the runs "
             "(‡ 1 run: its value alone, without an interval); steps and the largest gain are "
             "plain numbers.")
    return Table("training", "PPO training: final score and whether each run plateaued",
                 TRAINING_COLUMNS, rows, notes)


def _training_row(study: Study, label: str, cells: list[CellRecord]) -> Row:
    runs: dict[str, Plateau] = {}
    missing = []
    for cell in cells:
        stage = cell.stage("ppo")
        if not stage.done:
            missing.append(f"{cell.name}: {stage.describe()}")
        elif stage.key not in runs and (summary := plateau(study.reader.history(stage))):
            runs[stage.key] = summary
    incomplete = bool(missing)
    gains = [p.gain for p in runs.values() if p.gain is not None]
    values = {
        "steps": Value(_plain(max((p.steps for p in runs.values()), default=None), len(runs)),
                       incomplete),
        "final": Value(across_values([p.final_score for p in runs.values()]), incomplete),
        "gain": Value(across_values(gains), incomplete),
        "largest_gain": Value(_plain(max(gains, default=None), len(gains)), incomplete),
    }
    seeds = len({c.params.get("seed") for c in cells})
    return Row(label, seeds, values, missing=tuple(missing))


def _plain(value: float | None, runs: int) -> Estimate | None:
    """A number shown without an interval (a maximum, a count), over `runs` runs."""
    if value is None:
        return None
    return Estimate(value, None, max(runs, 1), 0, runs=max(runs, 1))


ALL_TABLES = (human_data, collision_severity, displacement, map_scaling, interactive, anchors,
              realism, single_vs_multi, kl_coef, idm_mode, expert_replay, training)


# Tables whose values are not per-agent estimates from episode records.
WEIGHTING_NOTES = {
    "realism": "Weighting: scene-weighted (the WOSAC metric scores scenes).",
    "training": "Weighting: each update's training score weighs by the episodes that ended in "
                "it.",
    "convention-switch": "Weighting: the right-side share weighs each episode once (distance "
                         "within it); the at-fault rate pools agent episodes.",
}
# Tables whose notes say what their values and intervals are (not the generic lines).
OWN_INTERVAL_NOTES = {"training", "convention-switch"}


def weighting_note(key: str, weighting: str) -> str | None:
    """The line saying which estimand a table's values are."""
    if key in WEIGHTING_NOTES:
        return WEIGHTING_NOTES[key]
    return f"Weighting: {weighting}, {WEIGHTING_TEXT[weighting]}."


PAPER_ABSENT = {
    "idm": "the paper reports IDM co-players only on the interactive subset, in the "
           "interactive table",
    "kl-coef": "the paper ran lambda 0 and 0.075 only (Table 1)",
    "training": "the paper gives its training curves as figures, not numbers",
    "convention-switch": "the paper argues that self-play finds arbitrary conventions but "
                         "does not measure them",
}
