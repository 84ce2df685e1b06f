"""The interactive subset: rank scenes by how strongly the SDC's logged path meets other agents'.

The rule (DESIGN section 7, after the paper's interactive subset: "the top-k scenarios by number
of segment crossings between the SDC's logged path and other agents' paths, optionally only
crossings at an angle"; the time window and the merge test are ours, so that two
paths that meet minutes apart, or a car merging into the SDC's lane without a strict crossing,
are judged as the interaction they are or are not):

Paths are the logged positions at valid steps, joined between consecutive valid steps. Another
agent j *interacts* with the SDC when, within `window_s` (default 3 s) of each other in time,
  - crossing: a segment of j's path properly intersects a segment of the SDC's path (the SDC
    passes the crossing point at step t, j at step u, |t - u| * dt <= window_s) at an angle of
    at least `min_angle_deg` between the two segments' directions (default 15 degrees: two
    noisy logged paths along one lane cross each other many times at tiny angles), or
  - merging: j starts farther than `merge_start_m` (3.5 m, about a lane width) from the SDC's
    path extended 100 m backwards along the SDC's first heading (so a car following in the
    SDC's lane is not merging) and later comes within `merge_reach_m` (1.0 m) of a point of the
    SDC's path that the SDC occupies within the window (j joins the SDC's lane ahead of or
    behind it).
A scene's score is the number of interacting agents; ties go to more crossing segment pairs,
then to the scenario id. Scenes without an SDC, or with a score of 0, are never selected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim import portable_math as pm
from sim.data.scenario import Scenario
from sim.data.store import ScenarioStore, StoreError, write_store
from sim.errors import SpicedError

BACKWARD_RAY_M = 100.0


@dataclass(frozen=True)
class InteractionRule:
    """Thresholds of the interaction test (see the module docstring)."""

    window_s: float = 3.0
    min_angle_deg: float = 15.0
    merge_start_m: float = 3.5
    merge_reach_m: float = 1.0

    def __post_init__(self) -> None:
        if self.window_s < 0 or not 0 <= self.min_angle_deg <= 90:
            raise SpicedError("window_s must be >= 0 and min_angle_deg in [0, 90]")
        if self.merge_reach_m < 0 or self.merge_start_m < self.merge_reach_m:
            raise SpicedError("need 0 <= merge_reach_m <= merge_start_m")


@dataclass(frozen=True)
class InteractionScore:
    """Interacting agents (crossing or merging), crossing ones, crossing segment pairs."""

    scenario_id: str
    agents: int
    crossing_agents: int
    merging_agents: int
    crossings: int


def _path(s: Scenario, a: int) -> tuple[np.ndarray, np.ndarray]:
    steps = np.flatnonzero(s.valid[a])
    return np.stack([s.x[a, steps], s.y[a, steps]], 1).astype(np.float64), steps


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def segment_crossings(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """bool [len(p)-1, len(q)-1]: segment i of polyline p properly crosses segment k of q
    (the endpoints of each lie strictly on both sides of the other)."""
    p0, p1, q0, q1 = p[:-1, None], p[1:, None], q[None, :-1], q[None, 1:]
    d, e = p1 - p0, q1 - q0

    def side(o, v, pt):
        return _cross(v[..., 0], v[..., 1], pt[..., 0] - o[..., 0], pt[..., 1] - o[..., 1])

    s1, s2 = side(p0, d, q0), side(p0, d, q1)
    s3, s4 = side(q0, e, p0), side(q0, e, p1)
    return (s1 * s2 < 0) & (s3 * s4 < 0)


def interaction_score(s: Scenario, rule: InteractionRule = InteractionRule()) -> InteractionScore:
    """How strongly the SDC's logged path meets the other agents' (module docstring)."""
    if s.sdc_index < 0:
        return InteractionScore(s.scenario_id, 0, 0, 0, 0)
    sdc, t_sdc = _path(s, s.sdc_index)
    window = rule.window_s / s.dt_s
    cos_min = pm.cos(np.radians(rule.min_angle_deg))
    crossing_agents = merging_agents = crossings = 0
    for a in range(s.num_agents):
        if a == s.sdc_index:
            continue
        path, t_a = _path(s, a)
        if len(path) < 2 or len(sdc) < 2:
            continue
        n = _crossing_pairs(sdc, t_sdc, path, t_a, window, cos_min)
        crossings += n
        if n:
            crossing_agents += 1
        elif _merges(sdc, t_sdc, path, t_a, window, rule):
            merging_agents += 1
    return InteractionScore(s.scenario_id, crossing_agents + merging_agents, crossing_agents,
                            merging_agents, crossings)


def _crossing_pairs(sdc, t_sdc, path, t_a, window, cos_min) -> int:
    hit = segment_crossings(sdc, path)
    # Each segment's time is the mean of its end steps: when the agent is about there.
    mid_sdc = 0.5 * (t_sdc[:-1] + t_sdc[1:])
    mid_a = 0.5 * (t_a[:-1] + t_a[1:])
    hit &= np.abs(mid_sdc[:, None] - mid_a[None, :]) <= window
    if cos_min < 1.0 and hit.any():
        d = np.diff(sdc, axis=0)
        e = np.diff(path, axis=0)
        i, k = np.nonzero(hit)
        cos = np.abs((d[i] * e[k]).sum(1)) / (np.hypot(*d[i].T) * np.hypot(*e[k].T))
        hit[i, k] = cos <= cos_min
    return int(hit.sum())


def polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance [P] from each point [P, 2] to the polyline `line` [L, 2] (L >= 2), m."""
    a, b = line[:-1][None], line[1:][None]
    d = b - a
    q = points[:, None]
    u = np.clip(((q - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0.0, 1.0)
    return np.hypot(*(a + u[..., None] * d - q).transpose(2, 0, 1)).min(axis=1)


def _merges(sdc, t_sdc, path, t_a, window, rule: InteractionRule) -> bool:
    # Where j starts is measured against the SDC's path extended backwards along its first
    # heading, so a car following in the SDC's lane does not count as merging into it.
    back = sdc[0] - BACKWARD_RAY_M * _unit(sdc[min(1, len(sdc) - 1)] - sdc[0])
    if polyline_distance(path[:1], np.vstack([back, sdc]))[0] <= rule.merge_start_m:
        return False
    dist = np.hypot(path[:, None, 0] - sdc[None, :, 0], path[:, None, 1] - sdc[None, :, 1])
    near = (dist <= rule.merge_reach_m) & (np.abs(t_a[:, None] - t_sdc[None, :]) <= window)
    return bool(near.any())


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.hypot(*v))
    return v / n if n > 0 else np.zeros(2)


def rank_interactive(scores: list[InteractionScore], top: int) -> list[InteractionScore]:
    """The `top` highest-scoring scenes with at least one interacting agent, best first."""
    if top < 1:
        raise SpicedError(f"--top must be >= 1, got {top}")
    kept = [sc for sc in scores if sc.agents > 0]
    kept.sort(key=lambda sc: (-sc.agents, -sc.crossings, sc.scenario_id))
    return kept[:top]


def filter_interactive(store_path, out, top: int = 200,
                       rule: InteractionRule = InteractionRule(), overwrite: bool = False,
                       on_progress=None) -> dict:
    """Write a store of the `top` most interactive scenes of `store_path` (every split; each
    scene keeps its split, as the split is a hash of the id with the same fractions).
    `on_progress(scanned, total)` is called after each batch of scored scenes."""
    from pathlib import Path


    store = ScenarioStore(store_path)
    out = Path(out)
    if out.exists() and not overwrite:
        raise StoreError(f"{out} already exists (use --overwrite to replace it)")
    if top < 1:
        raise SpicedError(f"--top must be >= 1, got {top}")
    ids = store.ids()
    scores = []
    for lo in range(0, len(ids), 256):
        scores += [interaction_score(s, rule) for s in store.read(ids[lo:lo + 256])]
        if on_progress is not None:
            on_progress(len(scores), len(ids))
    chosen = rank_interactive(scores, top)
    if not chosen:
        raise SpicedError(f"no scene of {store_path} has an interacting agent under the rule")
    fractions = tuple(store.manifest["split_fractions"].values())
    metadata = {"filtered_from": str(store_path), "interaction_rule": vars(rule).copy(),
                "top": top, "scores": {sc.scenario_id: sc.agents for sc in chosen}}
    wanted = [sc.scenario_id for sc in chosen]
    write_store(iter(store.read(wanted)), out, fractions=fractions, overwrite=overwrite,
                metadata=metadata)
    return {"out": str(out), "scanned": len(ids), "with_interaction":
            sum(sc.agents > 0 for sc in scores), "written": len(chosen),
            "top": [vars(sc) for sc in chosen[:10]]}
