"""Version 3's layouts: every family's geometry drawn from continuous ranges, as wide as the
geometry spread asks.

Versions 1 and 2 draw each layout from a few discrete values per parameter (two lane widths,
three roundabout radii, ...), so a store of thousands of scenes holds a few hundred layouts
and almost every held-out scene has a twin among the training scenes. Version 3 draws lane
counts per approach, lane widths, approach angles, curvature, arm and road lengths, ramp
geometry, roundabout radius, arm count (3-5) and lane count (one or two ring lanes) per scene.

The spread x in [0, 1] sets how wide: a continuous parameter is drawn uniformly between bounds
that move linearly from its narrow range (x = 0, most of them a single value) to its wide range
(x = 1); a discrete choice is drawn from its wide set with probability x, else from its narrow
set. At x = 0 the families come in a handful of layouts each.
"""

from __future__ import annotations

import numpy as np

from sim.generator.corridor import CorridorSpec, corridor_layout
from sim.generator.grid import GridSpec, grid_layout
from sim.generator.junction import JunctionSpec, junction_layout
from sim.generator.layout import Layout
from sim.generator.roundabout import RoundaboutSpec, roundabout_layout
from sim.generator.straight import LANE_CHANGE_LENGTH_M, StraightSpec, straight_layout

DEFAULT_SPREAD = 1.0
MPH = 0.44704
WALK_LIMIT_MPS = 2.0
# Speed limits drawn per scene (mph, every version); lanes of the main road share one, side
# roads another.
STRAIGHT_LIMITS_MPH = (30, 35, 40)
MAIN_LIMITS_MPH = (25, 30, 35)
SIDE_LIMITS_MPH = (20, 25)
# The curb check looks at every 4th path sample (1 m): between two samples a box's corners
# leave the chord by at most a few cm on the tightest (5 m) corners, well inside the 0.25 m
# margin it keeps, and the check costs a quarter (each scene now builds its own layout).
CLEARANCE_STRIDE = 4
# Layout draws a scene may try until every path clears the curbs and the stop lines.
LAYOUT_DRAWS = 4
# How far a bent main road bends at a junction (deg).
KINK_DEG = (6.0, 20.0)
# Right-turn lanes only where the next arm counter-clockwise is less than this far round.
TURN_LANE_MAX_GAP_DEG = 170.0
# Lane widths (m): narrow range, wide range.
LANE_WIDTH_M = ((3.6, 3.6), (3.1, 4.1))


def draw(rng: np.random.Generator, narrow: tuple[float, float], wide: tuple[float, float],
         x: float) -> float:
    """A continuous parameter: uniform between bounds moved from `narrow` toward `wide` by x."""
    lo = narrow[0] + x * (wide[0] - narrow[0])
    hi = narrow[1] + x * (wide[1] - narrow[1])
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


def pick(rng: np.random.Generator, narrow, wide, x: float, p=None):
    """A discrete choice: from the wide set (weights p) with probability x, else the narrow."""
    if rng.random() < x:
        return wide[int(rng.choice(len(wide), p=p))]
    return narrow[int(rng.integers(len(narrow)))]


def choose_layout(family: str, rng: np.random.Generator, x: float) -> tuple[Layout, np.ndarray]:
    """A version-3 layout of `family` at spread x and speed limits [3] (m/s) by limit class."""
    w = draw(rng, *LANE_WIDTH_M, x)
    if family in ("straight", "curved", "on_ramp"):
        main = float(rng.choice(STRAIGHT_LIMITS_MPH)) * MPH
        draw_spec, build = {"straight": (_straight, straight_layout),
                            "curved": (_curved, corridor_layout),
                            "on_ramp": (_ramp, corridor_layout)}[family]
        return build(draw_spec(rng, w, x)), np.array([main, main, WALK_LIMIT_MPS])
    main = float(rng.choice(MAIN_LIMITS_MPH)) * MPH
    side = min(main, float(rng.choice(SIDE_LIMITS_MPH)) * MPH)
    draw_spec, build = {"four_way": (_four_way, junction_layout),
                        "t_junction": (_t_junction, junction_layout),
                        "skewed": (_skewed, junction_layout),
                        "roundabout": (_roundabout, roundabout_layout),
                        "junction_grid": (_junction_grid, grid_layout)}[family]
    layout = None
    for _ in range(LAYOUT_DRAWS):
        try:
            layout = build(draw_spec(rng, w, x))
        except ValueError:
            continue  # a movement whose entry or exit curve cannot be joined: draw again
        if not layout.rejected_paths and layout.setback_violations == 0:
            break
    if layout is None:  # the narrow spread's geometry always joins
        layout = build(draw_spec(rng, draw(rng, *LANE_WIDTH_M, 0.0), 0.0))
    return layout, np.array([main, side, WALK_LIMIT_MPS])


# ----------------------------------------------------------------------------- roads


def _straight(rng, w: float, x: float) -> StraightSpec:
    """1-4 lanes each way, 160-520 m long; half of those with two or more lanes lose one."""
    lanes = int(pick(rng, (2, 3), (1, 2, 3, 4), x, p=[0.2, 0.35, 0.3, 0.15]))
    half = draw(rng, (150.0, 150.0), (80.0, 260.0), x)
    drop = lanes >= 2 and rng.random() < 0.5
    taper = draw(rng, (50.0, 50.0), (35.0, 70.0), x)
    # The dropped lane keeps room for one lane change before it ends, the taper ends 20 m
    # before the road does (short roads have no room for both: no drop).
    lo, hi = -half + 20.0 + LANE_CHANGE_LENGTH_M, half - 20.0 - taper
    drop = drop and hi >= lo
    drop_x = float(np.clip(draw(rng, (30.0, 30.0), (-20.0, 90.0), x), lo, max(lo, hi)))
    return StraightSpec("straight", lanes=lanes, lane_width_m=w, lane_drop=drop,
                        half_length_m=half, drop_x_m=drop_x, taper_m=taper,
                        clearance_stride=CLEARANCE_STRIDE)


def _bend(start: float, radius: float, sweep_deg: float, clothoid: float):
    """Curvature knots of one bend from station `start`: a clothoid in, an arc, a clothoid out,
    turning by sweep_deg in all (signed, left positive)."""
    kappa = np.sign(sweep_deg) / radius
    arc = max(np.deg2rad(abs(sweep_deg)) * radius - clothoid, 0.0)
    return [(start, 0.0), (start + clothoid, kappa), (start + clothoid + arc, kappa),
            (start + 2 * clothoid + arc, 0.0)]


def _curved(rng, w: float, x: float) -> CorridorSpec:
    """One bend or an S-bend, radius 70-500 m (log-uniform), turning 15-80 degrees, clothoids
    of 15-50 m, 1-4 lanes each way (not always as many both ways), a road of 260-380 m."""
    forward = int(pick(rng, (1, 2), (1, 2, 3, 4), x, p=[0.3, 0.35, 0.25, 0.1]))
    backward = forward if rng.random() < 0.6 else int(pick(rng, (1, 2), (1, 2, 3), x))
    length = draw(rng, (300.0, 300.0), (260.0, 380.0), x)
    radius = float(np.exp(draw(rng, (np.log(180.0),) * 2, (np.log(70.0), np.log(500.0)), x)))
    clothoid = draw(rng, (30.0, 30.0), (15.0, 50.0), x)
    lead = draw(rng, (40.0, 40.0), (15.0, 70.0), x)
    side = float(rng.choice([-1.0, 1.0]))
    room = length - 40.0 - lead
    if rng.random() < 0.4:
        gap = draw(rng, (10.0, 10.0), (0.0, 40.0), x)
        fits = (room - gap - 2 * clothoid) / (2 * radius)  # the largest sweep (rad) that fits
        sweep = min(draw(rng, (35.0, 35.0), (15.0, 55.0), x), np.rad2deg(fits)) * side
        arc = max(np.deg2rad(abs(sweep)) * radius - clothoid, 0.0)
        second = lead + 2 * clothoid + arc + gap
        knots = _bend(lead, radius, sweep, clothoid) + _bend(second, radius, -sweep, clothoid)
    else:
        fits = (room - clothoid) / radius
        sweep = min(draw(rng, (45.0, 45.0), (15.0, 80.0), x), np.rad2deg(fits)) * side
        knots = _bend(lead, radius, sweep, clothoid)
    return CorridorSpec("curved", forward, backward, w, tuple(knots), length_m=length)


def _ramp(rng, w: float, x: float) -> CorridorSpec:
    """A straight or gently curving road (radius 300-900 m) whose forward side an on-ramp joins:
    ramp start 8-26 m off the road, blend 70-150 m, acceleration lane 66-130 m (room for a
    lane change 5 m after the blend)."""
    forward = int(pick(rng, (2,), (1, 2, 3, 4), x, p=[0.25, 0.35, 0.3, 0.1]))
    backward = int(pick(rng, (1, 2), (1, 2, 3), x))
    bent = rng.random() < 0.6
    radius = draw(rng, (500.0, 500.0), (300.0, 900.0), x)
    kappa = float(rng.choice([-1.0, 1.0])) / radius if bent else 0.0
    ramp = (draw(rng, (16.0, 16.0), (8.0, 26.0), x), draw(rng, (105.0, 105.0), (70.0, 150.0), x),
            draw(rng, (88.0, 88.0), (66.0, 130.0), x))
    # The taper (50 m) and 40 m of road beyond it fit after the acceleration lane.
    length = max(draw(rng, (300.0, 300.0), (260.0, 360.0), x), ramp[1] + ramp[2] + 90.0)
    return CorridorSpec("on_ramp", forward, backward, w, ((0.0, kappa),), length_m=length,
                        ramp=ramp)


# ----------------------------------------------------------------------------- junctions


def _control(rng, arms: int) -> tuple[bool, bool]:
    """(all-way stop, signal): two-way stop, all-way stop or lights."""
    control = rng.choice(["two_way_stop", "all_way_stop", "signal"], p=[0.4, 0.25, 0.35])
    return control == "all_way_stop", control == "signal" and arms == 4


def _arms(rng, x: float, arm_deg, main, lane_counts) -> dict:
    """The junction's arms in counter-clockwise order, each with its own length (55-150 m) and,
    now and then, a right-turn lane (one more lane in than out) where the curb on the
    approach's right rounds a corner (a straight curb runs on at the arm's width)."""
    order = np.argsort(np.mod(arm_deg, 360.0), kind="stable")
    deg = np.mod(np.asarray(arm_deg, float), 360.0)
    gap = {int(i): float((deg[order[(k + 1) % len(order)]] - deg[i]) % 360.0)
           for k, i in enumerate(order)}
    lanes_in = [n + int(rng.random() < 0.3 * x and gap[i] < TURN_LANE_MAX_GAP_DEG)
                for i, n in enumerate(lane_counts)]
    lengths = [draw(rng, (95.0, 95.0), (55.0, 150.0), x) for _ in arm_deg]
    return dict(arm_deg=tuple(float(np.mod(arm_deg[i], 360.0)) for i in order),
                lanes_in=tuple(lanes_in[i] for i in order),
                lanes_out=tuple(lane_counts[i] for i in order),
                main=tuple(bool(main[i]) for i in order),
                arm_lengths_m=tuple(lengths[i] for i in order))


def _corner(rng, x: float) -> float:
    return draw(rng, (7.5, 7.5), (5.0, 12.0), x)


def _four_way(rng, w: float, x: float) -> JunctionSpec:
    """Arms near right angles (within 6 degrees), 1-3 lanes on the main road, 1-2 (or 3) on
    the side road."""
    n_main = int(pick(rng, (1, 2), (1, 2, 3), x, p=[0.35, 0.45, 0.2]))
    n_side = int(pick(rng, (1,), (1, 2, 3), x, p=[0.5, 0.35, 0.15])) if n_main > 1 else 1
    jitter = [draw(rng, (0.0, 0.0), (-6.0, 6.0), x) for _ in range(3)]
    arms = [0.0, 90.0 + jitter[0], 180.0 + jitter[1], 270.0 + jitter[2]]
    all_stop, signal = _control(rng, 4)
    return JunctionSpec("four_way", **_arms(rng, x, arms, (True, False, True, False),
                                           (n_main, n_side, n_main, n_side)),
                        all_stop=all_stop, lane_width_m=w, corner_radius_m=_corner(rng, x),
                        signal=signal, clearance_stride=CLEARANCE_STRIDE)


def _kink(rng, x: float) -> float:
    """How far (deg) the main road bends at the junction: straight, or (with probability x / 2)
    6-20 degrees. A curb is straight only where two arms are exactly opposite, and one round a
    corner of nearly 180 degrees would need a vast radius, so nothing in between."""
    return float(rng.uniform(*KINK_DEG)) if rng.random() < 0.5 * x else 0.0


def _t_junction(rng, w: float, x: float) -> JunctionSpec:
    """A main road (1-3 lanes, straight or bent 6-20 degrees toward the stem) and a stem of
    1-2 lanes within 10 degrees of square, stop sign on the stem."""
    n_main = int(pick(rng, (1, 2), (1, 2, 3), x, p=[0.4, 0.4, 0.2]))
    n_stem = int(pick(rng, (1,), (1, 2), x))
    # Bent away from the stem the curb opposite would turn a reflex corner, which the
    # junction layout does not build.
    kink = -_kink(rng, x)
    stem = 270.0 + draw(rng, (0.0, 0.0), (-10.0, 10.0), x)
    return JunctionSpec("t_junction", **_arms(rng, x, [0.0, 180.0 + kink, stem],
                                             (True, True, False), (n_main, n_main, n_stem)),
                        all_stop=False, lane_width_m=w, corner_radius_m=_corner(rng, x),
                        clearance_stride=CLEARANCE_STRIDE)


def _skewed(rng, w: float, x: float) -> JunctionSpec:
    """The side road at 60-82 or 98-120 degrees to the main road (straight or bent 6-20
    degrees; with three arms toward the side road), three or four arms with 1-3 lanes each."""
    skew = 90.0 + float(rng.choice([-1.0, 1.0])) * draw(rng, (20.0, 20.0), (8.0, 30.0), x)
    four = rng.random() < 0.65
    kink = _kink(rng, x) * (float(rng.choice([-1.0, 1.0])) if four else 1.0)
    arms = [0.0, 180.0 + kink, skew] + ([180.0 + skew + kink] if four else [])
    n_main = int(pick(rng, (1, 2), (1, 2, 3), x, p=[0.4, 0.4, 0.2]))
    lanes = [n_main, n_main] + [int(pick(rng, (1, 2), (1, 2, 3), x, p=[0.45, 0.4, 0.15]))
                                for _ in arms[2:]]
    all_stop, signal = _control(rng, len(arms))
    return JunctionSpec("skewed", **_arms(rng, x, arms, [True, True] + [False] * (len(arms) - 2),
                                         lanes),
                        all_stop=all_stop, lane_width_m=w, corner_radius_m=_corner(rng, x),
                        signal=signal, clearance_stride=CLEARANCE_STRIDE)


def _junction_grid(rng, w: float, x: float) -> GridSpec:
    """2-4 junctions 120-180 m apart (so that the diversity signature, which chains lane
    branch points within 60 m, counts each apart) along a main road of 1-2 lanes each way:
    lights at one (or more), stop signs at another (or more; two-way or all-way); a junction
    with lights has side roads both ways, one with stop signs both ways or (a T) one."""
    count = int(pick(rng, (2,), (2, 3, 4), x, p=[0.45, 0.35, 0.2]))
    lit, stopped = rng.choice(count, 2, replace=False)
    signal = [k == lit or (k != stopped and rng.random() < 0.3) for k in range(count)]
    side = [rng.choice(["both", "north", "south"], p=[0.6, 0.2, 0.2]) for _ in range(count)]
    side = ["both" if lit_k else s for lit_k, s in zip(signal, side, strict=True)]
    return GridSpec("junction_grid",
                    spacing_m=tuple(draw(rng, (140.0, 140.0), (120.0, 180.0), x)
                                    for _ in range(count - 1)),
                    north=tuple(s != "south" for s in side),
                    south=tuple(s != "north" for s in side),
                    signal=tuple(bool(v) for v in signal),
                    all_stop=tuple(bool(not v and rng.random() < 0.35) for v in signal),
                    main_lanes=int(pick(rng, (1,), (1, 2), x, p=[0.5, 0.5])), lane_width_m=w,
                    corner_radius_m=_corner(rng, x),
                    main_arm_m=draw(rng, (70.0, 70.0), (55.0, 110.0), x),
                    side_arm_m=draw(rng, (65.0, 65.0), (50.0, 100.0), x),
                    clearance_stride=CLEARANCE_STRIDE)


def _roundabout(rng, w: float, x: float) -> RoundaboutSpec:
    """3-5 arms spread evenly give or take 20 degrees (never more than 180 apart), a ring of
    radius 12-26 m, one lane or (on rings of 16 m and more) two; the first arm and the one
    opposite form the main road."""
    m = int(pick(rng, (4,), (3, 4, 5), x, p=[0.3, 0.45, 0.25]))
    jitter = np.array([draw(rng, (0.0, 0.0), (-20.0, 20.0), x) for _ in range(m)])
    arm_deg = np.sort(np.mod(np.arange(m) * 360.0 / m + jitter * (np.arange(m) > 0), 360.0))
    radius = draw(rng, (17.0, 17.0), (12.0, 26.0), x)
    lanes = 2 if radius >= 16.0 and rng.random() < 0.4 * x else 1
    main = tuple(bool(k in (0, m // 2)) for k in range(m))
    return RoundaboutSpec("roundabout", tuple(float(a) for a in arm_deg), main, w, radius,
                          fillet_m=draw(rng, (10.0, 10.0), (7.0, 14.0), x),
                          arm_length_m=draw(rng, (80.0, 80.0), (55.0, 130.0), x), lanes=lanes,
                          clearance_stride=CLEARANCE_STRIDE)
