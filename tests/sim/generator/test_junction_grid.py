"""The junction-grid family on the scene contract, and what makes it a grid: 2-4 junctions in
one scene with lights at some and stop signs at others, drivers that go on through a second
junction (the kernel's hand-off, compared with its numpy twin), layouts clear of the curbs,
its own place in the diversity signature, and opt-in only."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from sim.data.diversity import FIELDS, signature
from sim.data.scenario import RoadType
from sim.data.store import ScenarioStore
from sim.generator import (
    DEFAULT_FAMILIES,
    GeneratorError,
    driving,
    generate_scene,
    generate_store,
    scene,
    spread,
)
from sim.generator.grid import FAMILY, grid_layout
from tests import generator_contract as contract
from tests import generator_oracle as oracle
from tests.cli_helpers import spiced

SCENES = 10
JUNCTIONS = FIELDS.index("junctions")


@pytest.fixture(scope="module", params=["right", "left"])
def scenes(request):
    return [generate_scene(i, seed=17, families=[FAMILY], traffic_side=request.param)
            for i in range(SCENES)]


def test_scene_contract(scenes):
    contract.assert_scene_contract(scenes)
    assert all(g.family == FAMILY for g in scenes)
    counts = np.array([g.scenario.num_agents for g in scenes])
    assert counts.max() <= 40 and np.mean(counts >= 10) >= 0.8, counts


def test_dialled_grids_keep_the_contract():
    scenes = [generate_scene(i, seed=18, families=[FAMILY], density=2.0,
                             agent_mix="vru_heavy") for i in range(6)]
    contract.assert_scene_contract(scenes)


def test_mixed_controls_and_several_junctions(scenes):
    """Every scene has lanes facing lights and a stop sign, and its lane graph 2-4 junctions
    (the diversity signature's count, which no default family's scenes reach)."""
    grid_count = {g.scenario.scenario_id: _junction_count(g) for g in scenes}
    for g in scenes:
        s = g.scenario
        assert s.tl_lane_id.size > 0 and s.count_roads(RoadType.STOP_SIGN) > 0, s.scenario_id
        assert (s.tl_state == 4).any() and (s.tl_state == 6).any()  # STOP and GO both shown
        sig = signature(s.road_points, s.road_offsets, s.road_type)
        assert sig[JUNCTIONS] == grid_count[s.scenario_id] and 2 <= sig[JUNCTIONS] <= 4, sig
    others = [generate_scene(i, seed=17).scenario for i in range(14)]
    assert max(signature(s.road_points, s.road_offsets, s.road_type)[JUNCTIONS]
               for s in others) <= 1


def _junction_count(g) -> int:
    """Junctions of a scene counted apart from the signature: groups of crosswalks (one per arm)
    whose centres lie within 45 m of another of the group (a junction's arms' crosswalks are
    at most about 40 m from their neighbours', two junctions' at least 65 m apart)."""
    centres = [shapely.Point(p[:, :2].astype(float).mean(0)).buffer(22.5)
               for p in g.scenario.roads_of_type(RoadType.CROSSWALK)]
    merged = shapely.unary_union(centres)
    return len(getattr(merged, "geoms", [merged]))


def _grid_traffic(index: int):
    rng = np.random.default_rng([24, index, 0])
    layout, limits = spread.choose_layout(FAMILY, rng, 1.0)
    pop = scene._Population(rng)
    scene.populate(FAMILY, layout, limits, pop)
    drivers, _ = pop.drivers()
    return layout, limits, drivers, scene.signal_plan(layout, rng, 111)


def _hand_offs(layout, p_hist) -> int:
    """Steps at which a driver moved from a path onto one that starts on its exit lane."""
    before, after = p_hist[:, :-1], p_hist[:, 1:]
    moved = before != after
    return int((moved & (layout.path_segments[after, 0] == layout.path_segments[before, 2]))
               .sum())


def test_traffic_kernel_matches_numpy_twin_through_hand_offs():
    handed = 0
    for index in range(3):
        layout, limits, drivers, signal = _grid_traffic(index)
        assert drivers.route is not None and (drivers.route >= 0).any()
        s_fast, p_fast = driving.simulate(layout, drivers, limits, 111, signal)
        s_slow, p_slow = oracle.simulate_numpy(layout, drivers, limits, 111, signal)
        np.testing.assert_array_equal(p_fast, p_slow)
        np.testing.assert_allclose(s_fast, s_slow, rtol=0, atol=1e-9)
        handed += _hand_offs(layout, p_fast)
    assert handed > 0  # drivers went on through a second junction, so that branch was compared


def test_every_grid_layout_clears_the_curbs():
    for x in (0.0, 1.0):
        for i in range(12):
            rng = np.random.default_rng([3, i])
            spec = spread._junction_grid(rng, spread.draw(rng, *spread.LANE_WIDTH_M, x), x)
            layout = grid_layout(spec)
            assert not layout.rejected_paths and layout.setback_violations == 0, spec
            assert any(spec.signal) and not all(spec.signal)
            assert 2 <= spec.count <= 4


def test_opt_in_from_version_3(tmp_path):
    assert all(FAMILY not in mix for mix in DEFAULT_FAMILIES.values())
    with pytest.raises(GeneratorError, match="needs generator version >= 3"):
        generate_scene(0, seed=1, families=[FAMILY], version=2)
    proc = spiced("data", "generate", tmp_path / "grid", "--n", "2", "--family", FAMILY)
    assert proc.returncode == 0, proc.stderr
    ids = ScenarioStore(tmp_path / "grid").ids()
    assert len(ids) == 2 and all(i.startswith(f"gen-{FAMILY}-s0-") for i in ids)
    generate_store(tmp_path / "mixed", n=4, seed=2, families=["straight", FAMILY])
