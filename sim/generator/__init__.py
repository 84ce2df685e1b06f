"""Procedural scenarios: the embedded default data source (no download needed).

Scene families (`FAMILIES`): a straight multi-lane two-way road with lane changes and sometimes
a lane drop that forces merges, a 4-way junction (two-way stop, all-way stop or traffic lights),
a T-junction (stop sign on the stem), a curved road (clothoid bends and S-bends, 1-3 lanes each
way), an on-ramp whose acceleration lane ends (its drivers merge into gaps) and a skewed
junction (side road at 60-120 degrees, kinked main road, 3-4 arms with their own lane counts)
and a roundabout (3-5 arms, yield on entry; one ring lane, or two from version 3 on).
Which families a plain call draws from depends on the generator version (`DEFAULT_FAMILIES`).
Versions 1 and 2 draw each layout from a few discrete values per parameter; version 3 draws
every family's geometry from continuous ranges as wide as `geometry_spread` (0..1) asks
(`sim.generator.spread`), and its traffic as dense (`density`) and with as many pedestrians and
cyclists (`agent_mix`) as the traffic dials ask (`sim.generator.dials`; the defaults give the
scenes generated without them, bit for bit).
Roads carry lanes, road lines and road edges (curbs with rounded corners); junctions also
crosswalks, and stop signs or light states per lane.
Traffic comes from a rule-based "human" driver population (see `sim.generator.driving`):
vehicles, cyclists and pedestrians whose logged tracks never overlap, stay off the curbs, keep
|acceleration| <= 4 m/s^2 and speeds within the lane limit + 10 %. Scenes have the WOMD shape:
91 steps at 10 Hz, current time index 10, one vehicle marked as the SDC. Scene i of a seed is
the same whatever n is. Scenario ids read `gen-<family>[-left]-s<seed>-<i:06d>`.

Per-lane speed limits are not part of the scenario format: `generate_scene` returns them beside
the scenario (`GeneratedScene.lane_speed_limit_mps`, by lane road id).

`traffic_side="left"` mirrors every scene (y -> -y), which turns right-hand traffic into
left-hand traffic with all geometry and rules intact.

Opt-in families (`OPT_IN_FAMILIES`) are drawn only when named, never by a version's default
mix: `either_way` (`sim.generator.either_way`), an unmarked road on which no driving side is
forced, and `junction_grid` (`sim.generator.grid`, version 3 on), 2-4 junctions along one main
road with lights at some and stop signs at others, whose drivers go on through several.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor
from functools import partial
from pathlib import Path

import numpy as np

from sim.data.scenario import Scenario
from sim.data.store import write_store
from sim.errors import SpicedError
from sim.generator import parallel, scene
from sim.generator.dials import (
    AGENT_MIX_NAMES,
    DEFAULT_DENSITY,
    DEFAULT_MIX,
    DENSITY_MIN,
    WOMD_MAX_AGENTS,
    TrafficDials,
)
from sim.generator.either_way import build_either_way
from sim.generator.scene import GeneratedScene, build_scene
from sim.generator.spread import DEFAULT_SPREAD

FAMILIES: tuple[str, ...] = ("straight", "four_way", "t_junction", "curved", "on_ramp",
                             "skewed", "roundabout")
TRAFFIC_SIDES: tuple[str, ...] = ("right", "left")
# The version a store's manifest records. Each version fixes the default family mix and how
# layouts are drawn: under versions 1 and 2 a family's scenes are the same, so scene i of a seed
# changes between them only through the family drawn for it; version 3 draws every layout from
# continuous ranges (its scenes differ from version 2's in every family). Older stores
# regenerate with version=1 or version=2.
GENERATOR_VERSION = 3
DEFAULT_FAMILIES: dict[int, tuple[str, ...]] = {
    1: ("straight", "four_way", "t_junction"),
    2: ("straight", "four_way", "t_junction", "curved", "on_ramp", "skewed", "roundabout"),
    3: ("straight", "four_way", "t_junction", "curved", "on_ramp", "skewed", "roundabout"),
}
# The first version whose layouts take a geometry spread, and whose traffic takes dials.
SPREAD_SINCE = 3
DIALS_SINCE = 3
# The densest traffic whose agent cap stays within the WOMD shape.
DENSITY_MAX = WOMD_MAX_AGENTS / scene.MAX_AGENTS
# The generator version that introduced each family.
FAMILY_SINCE: dict[str, int] = {"straight": 1, "four_way": 1, "t_junction": 1, "curved": 2,
                                "on_ramp": 2, "skewed": 2, "roundabout": 2, "junction_grid": 3}
# Families for experiments of their own, outside every default mix (so stores of the default
# mix stay as they are); any generator version draws them when named.
OPT_IN_FAMILIES: tuple[str, ...] = ("either_way", "junction_grid")
MAX_ATTEMPTS = 8


class GeneratorError(SpicedError):
    """Bad generator settings (unknown family or traffic side, negative seed or count, a
    geometry spread or traffic dial out of range or for a version without one)."""


def layout_spread(version: int, geometry_spread: float | None) -> float | None:
    """The geometry spread a version's layouts are drawn with: None for versions 1 and 2 (which
    have none; asking for one is an error), else the given one (default `DEFAULT_SPREAD`)."""
    if version not in DEFAULT_FAMILIES:
        raise GeneratorError(f"unknown generator version {version}; choose one of "
                             f"{', '.join(map(str, DEFAULT_FAMILIES))}")
    if version < SPREAD_SINCE:
        if geometry_spread is not None:
            raise GeneratorError(f"geometry spread needs generator version >= {SPREAD_SINCE}, "
                                 f"not {version}")
        return None
    x = DEFAULT_SPREAD if geometry_spread is None else float(geometry_spread)
    if not 0.0 <= x <= 1.0:
        raise GeneratorError(f"geometry spread must be in [0, 1], got {geometry_spread}")
    return x


def traffic_dials(version: int, density: float | None = None,
                  agent_mix: str | None = None) -> TrafficDials:
    """The traffic dials a version's scenes are populated with: the defaults (None) at every
    version, other values from `DIALS_SINCE` on, density within [`DENSITY_MIN`,
    `DENSITY_MAX`] (denser traffic could not keep the WOMD shape)."""
    dials = TrafficDials(DEFAULT_DENSITY if density is None else float(density),
                         DEFAULT_MIX if agent_mix is None else agent_mix)
    if agent_mix is not None and agent_mix not in AGENT_MIX_NAMES:
        raise GeneratorError(f"unknown agent mix {agent_mix!r}; choose one of "
                             f"{', '.join(AGENT_MIX_NAMES)}")
    if density is not None and not DENSITY_MIN <= float(density) <= DENSITY_MAX:
        raise GeneratorError(f"density must be in [{DENSITY_MIN:g}, {DENSITY_MAX:g}] (denser "
                             f"scenes would hold more than the {WOMD_MAX_AGENTS} agents of the "
                             f"WOMD shape), got {density}")
    if version < DIALS_SINCE and not dials.is_default():
        raise GeneratorError(f"density and agent mix need generator version >= {DIALS_SINCE}, "
                             f"not {version}")
    return dials


def check_settings(n: int, seed: int, families: Sequence[str] | None,
                   traffic_side: str, version: int = GENERATOR_VERSION,
                   geometry_spread: float | None = None, density: float | None = None,
                   agent_mix: str | None = None) -> tuple[str, ...]:
    """Validate settings; returns the families to draw from (by default the version's mix)."""
    layout_spread(version, geometry_spread)
    dials = traffic_dials(version, density, agent_mix)
    if n < 0:
        raise GeneratorError(f"number of scenarios must be >= 0, got {n}")
    if seed < 0:
        raise GeneratorError(f"seed must be >= 0, got {seed}")
    if traffic_side not in TRAFFIC_SIDES:
        raise GeneratorError(f"unknown traffic side {traffic_side!r}; choose one of "
                             f"{', '.join(TRAFFIC_SIDES)}")
    if isinstance(families, str):
        families = [families]
    chosen = tuple(families) if families else DEFAULT_FAMILIES[version]
    unknown = [f for f in chosen if f not in FAMILIES + OPT_IN_FAMILIES]
    if unknown:
        raise GeneratorError(f"unknown scene family {unknown[0]!r}; choose from "
                             f"{', '.join(FAMILIES + OPT_IN_FAMILIES)}")
    newer = [f for f in chosen if FAMILY_SINCE.get(f, 1) > version]
    if newer:
        raise GeneratorError(f"scene family {newer[0]!r} needs generator version "
                             f">= {FAMILY_SINCE[newer[0]]}, not {version}")
    if "either_way" in chosen and not dials.is_default():
        raise GeneratorError("either_way scenes have a fixed reference drive: density and "
                             "agent mix do not apply to them")
    return tuple(dict.fromkeys(chosen))


def scenario_id(family: str, seed: int, index: int, traffic_side: str) -> str:
    side = "" if traffic_side == "right" else f"-{traffic_side}"
    return f"gen-{family}{side}-s{seed}-{index:06d}"


def generate_scene(index: int, seed: int = 0, families: Sequence[str] | None = None,
                   traffic_side: str = "right", version: int = GENERATOR_VERSION,
                   geometry_spread: float | None = None, density: float | None = None,
                   agent_mix: str | None = None) -> GeneratedScene:
    """Scene `index` of `seed` with its lane speed limits (what `Scenario` cannot hold);
    `version` picks the default family mix and how layouts are drawn, `geometry_spread`
    (version 3 on; default `DEFAULT_SPREAD`) how widely, `density` and `agent_mix` (version 3
    on; defaults 1 and mixed) the traffic placed (`sim.generator.dials`)."""
    chosen = check_settings(0, seed, families, traffic_side, version, geometry_spread, density,
                            agent_mix)
    x = layout_spread(version, geometry_spread)
    dials = traffic_dials(version, density, agent_mix)
    family = chosen[int(np.random.default_rng([seed, index]).integers(len(chosen)))]
    sid = scenario_id(family, seed, index, traffic_side)
    if family == "either_way":
        return build_either_way(seed, index, 0, traffic_side, sid)
    for attempt in range(MAX_ATTEMPTS):
        built = build_scene(family, seed, index, attempt, traffic_side, sid, x, dials)
        if built is not None:
            return built
    raise GeneratorError(f"could not generate scenario {sid} in {MAX_ATTEMPTS} attempts")


def generate_scenarios(n: int, seed: int = 0, families: Sequence[str] | None = None,
                       traffic_side: str = "right", version: int = GENERATOR_VERSION,
                       geometry_spread: float | None = None, density: float | None = None,
                       agent_mix: str | None = None, workers: int = 1,
                       pool: Executor | None = None) -> Iterator[Scenario]:
    """Scenes 0..n-1 of `seed`, lazily; deterministic, and scene i does not depend on n.
    `workers` > 1 builds them in as many spawned processes (in `pool`, of that size, where
    given; `sim.generator.parallel`), the same scenes in the same order."""
    chosen = check_settings(n, seed, families, traffic_side, version, geometry_spread, density,
                            agent_mix)
    if workers < 1:
        raise GeneratorError(f"workers must be >= 1, got {workers}")
    settings = dict(seed=seed, families=chosen, traffic_side=traffic_side, version=version,
                    geometry_spread=geometry_spread, density=density, agent_mix=agent_mix)
    if workers == 1 and pool is None:
        for i in range(n):
            yield generate_scene(i, **settings).scenario
        return
    own = parallel.scene_pool(workers) if pool is None else None
    try:
        yield from parallel.ordered_map(partial(_scene_chunk, settings), parallel.chunks(n),
                                        pool or own, in_flight=2 * workers)
    finally:
        if own is not None:
            own.shutdown(wait=True, cancel_futures=True)


def _scene_chunk(settings: dict, indices: range) -> list[Scenario]:
    """The scenarios of scenes `indices` (a worker's task: a top-level function, picklable)."""
    return [generate_scene(i, **settings).scenario for i in indices]


def generate_store(out, n: int, seed: int = 0, families=None, traffic_side: str = "right",
                   overwrite: bool = False,
                   on_progress: Callable[[int, int], None] | None = None,
                   version: int = GENERATOR_VERSION,
                   geometry_spread: float | None = None, density: float | None = None,
                   agent_mix: str | None = None, workers: int = 1) -> dict:
    """Generate n scenes into a new store at `out`; returns its manifest. The manifest's
    metadata records the generator settings, its version (and from version 3 the geometry
    spread and the traffic dials) included (version=1 or 2 rewrites such a store scene for
    scene). `on_progress(done, n)` is called after each scene; `workers` processes build them
    (the store is the same for any number)."""
    chosen = check_settings(n, seed, families, traffic_side, version, geometry_spread, density,
                            agent_mix)
    x = layout_spread(version, geometry_spread)
    dials = traffic_dials(version, density, agent_mix)
    metadata = {"generator": {
        "version": version, "n": n, "seed": seed, "families": list(chosen),
        "traffic_side": traffic_side,
        # Per-lane limits are not part of the scenario format; these are the values drawn from.
        "speed_limits_mph": {"straight": list(scene.STRAIGHT_LIMITS_MPH),
                             "junction_main_road": list(scene.MAIN_LIMITS_MPH),
                             "junction_side_road": list(scene.SIDE_LIMITS_MPH)},
    }}
    if version >= 2:
        metadata["generator"]["speed_limits_mph"]["curved_and_on_ramp"] = list(
            scene.STRAIGHT_LIMITS_MPH)
    if x is not None:
        metadata["generator"]["geometry_spread"] = x
    if version >= DIALS_SINCE:
        metadata["generator"].update(density=dials.density, agent_mix=dials.agent_mix)
    scenes = _counted(generate_scenarios(n, seed, chosen, traffic_side, version, x, density,
                                         agent_mix, workers), n, on_progress)
    return write_store(scenes, Path(out), overwrite=overwrite, metadata=metadata)


def _counted(items: Iterator[Scenario], total: int,
             on_progress: Callable[[int, int], None] | None) -> Iterator[Scenario]:
    for done, item in enumerate(items, start=1):
        yield item
        if on_progress is not None:
            on_progress(done, total)
