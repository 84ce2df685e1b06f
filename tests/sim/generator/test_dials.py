"""The traffic dials (density and agent mix): the defaults leave every scene as it was, denser
traffic holds more agents, the mix moves the shares of pedestrians and cyclists, dialled scenes
keep the scene contract and the WOMD shape, and bad dials are one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments.pipeline import limits
from sim.data.scenario import AgentType
from sim.data.store import ScenarioStore
from sim.generator import (
    DENSITY_MAX,
    DENSITY_MIN,
    GENERATOR_VERSION,
    GeneratorError,
    generate_scene,
    generate_store,
    scene,
)
from sim.generator.dials import AGENT_MIX_NAMES, WOMD_MAX_AGENTS, TrafficDials
from tests import generator_contract as contract
from tests.cli_helpers import assert_clean_error, spiced

SCENES = 20


def _scenes(seed: int, count: int = SCENES, **dials) -> list:
    return [generate_scene(i, seed=seed, **dials) for i in range(count)]


def _counts(scenes) -> np.ndarray:
    return np.array([g.scenario.num_agents for g in scenes])


def _shares(scenes) -> dict[int, float]:
    types = np.concatenate([g.scenario.agent_type for g in scenes])
    return {int(t): float(np.mean(types == t)) for t in AgentType}


@pytest.fixture(scope="module")
def plain():
    return _scenes(6)


def test_default_dials_leave_every_scene_bit_identical(tmp_path):
    """Given explicitly (at version 3, and at version 2, which has no dials), the defaults
    write the store that no dials write, content digest for content digest."""
    for version in (2, 3):
        generate_store(tmp_path / f"none{version}", n=6, seed=4, version=version)
        generate_store(tmp_path / f"dials{version}", n=6, seed=4, version=version,
                       density=1.0, agent_mix="mixed")
        a, b = (ScenarioStore(tmp_path / f"{k}{version}") for k in ("none", "dials"))
        assert a.content_digest() == b.content_digest()
    generate_store(tmp_path / "dense", n=6, seed=4, density=1.5)
    assert ScenarioStore(tmp_path / "dense").content_digest() != \
        ScenarioStore(tmp_path / "none3").content_digest()


def test_denser_traffic_holds_more_agents(plain):
    """Same seed, so the same layouts: the agents per scene move with the density."""
    base = _counts(plain).mean()
    dense = _counts(_scenes(6, density=2.0)).mean()
    sparse = _counts(_scenes(6, density=0.5)).mean()
    assert dense > 1.4 * base and sparse < 0.75 * base, (sparse, base, dense)


def test_the_agent_mix_moves_the_shares(plain):
    mixed = _shares(plain)
    assert mixed[AgentType.PEDESTRIAN] > 0.05 and mixed[AgentType.CYCLIST] > 0.01
    vehicles = _shares(_scenes(6, agent_mix="vehicles"))
    assert vehicles[AgentType.VEHICLE] == 1.0
    heavy = _shares(_scenes(6, agent_mix="vru_heavy"))
    for kind in (AgentType.PEDESTRIAN, AgentType.CYCLIST):
        assert heavy[kind] > 1.6 * mixed[kind], (kind, mixed, heavy)


@pytest.mark.parametrize("dials", [{"density": DENSITY_MAX}, {"density": DENSITY_MIN},
                                   {"density": 2.0, "agent_mix": "vru_heavy"},
                                   {"agent_mix": "vehicles"}],
                         ids=lambda d: "-".join(map(str, d.values())))
def test_dialled_scenes_keep_the_scene_contract(dials):
    scenes = _scenes(8, count=14, **dials)
    assert {g.family for g in scenes} >= {"straight", "four_way", "roundabout"}
    contract.assert_scene_contract(scenes)


def test_the_densest_traffic_keeps_the_womd_shape():
    cap = TrafficDials(DENSITY_MAX).agent_cap(scene.MAX_AGENTS)
    assert cap == WOMD_MAX_AGENTS
    counts = _counts(_scenes(9, count=12, density=DENSITY_MAX, families=["straight"]))
    assert counts.max() <= WOMD_MAX_AGENTS and counts.max() > scene.MAX_AGENTS, counts


@pytest.mark.parametrize("kwargs, fragment", [
    ({"density": 2.0, "version": 2}, "need generator version >= 3, not 2"),
    ({"agent_mix": "vru_heavy", "version": 1}, "need generator version >= 3, not 1"),
    ({"density": 0.0}, "density must be in [0.25, 3.2]"),
    ({"density": 5.0}, "more than the 128 agents of the WOMD shape"),
    ({"density": float("nan")}, "density must be in"),
    ({"agent_mix": "bikes"}, "unknown agent mix 'bikes'; choose one of mixed"),
    ({"density": 2.0, "families": ["either_way"]}, "either_way"),
])
def test_bad_dials_are_one_line_errors(kwargs, fragment):
    with pytest.raises(GeneratorError) as info:
        generate_scene(0, seed=1, **kwargs)
    assert fragment in str(info.value) and "\n" not in str(info.value)


def test_the_manifest_records_the_dials(tmp_path):
    meta = generate_store(tmp_path / "a", n=2, seed=1, density=0.5,
                          agent_mix="vehicles")["metadata"]["generator"]
    assert meta["density"] == 0.5 and meta["agent_mix"] == "vehicles"
    plain = generate_store(tmp_path / "b", n=2, seed=1)["metadata"]["generator"]
    assert plain["density"] == 1.0 and plain["agent_mix"] == "mixed"
    old = generate_store(tmp_path / "c", n=2, seed=1, version=2)["metadata"]["generator"]
    assert "density" not in old and "agent_mix" not in old


def test_cli_generate_with_dials(tmp_path):
    assert (limits.GENERATOR_DENSITY_MIN, limits.GENERATOR_DENSITY_MAX) == (DENSITY_MIN,
                                                                            DENSITY_MAX)
    assert limits.GENERATOR_VERSION_MAX == GENERATOR_VERSION
    proc = spiced("data", "generate", tmp_path / "dense", "--n", "2", "--density", "2",
                  "--agent-mix", "vehicles", "--family", "four_way", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["density"] == 2.0 and out["agent_mix"] == "vehicles"
    meta = ScenarioStore(tmp_path / "dense").manifest["metadata"]["generator"]
    assert meta["density"] == 2.0 and meta["agent_mix"] == "vehicles"
    assert set(AGENT_MIX_NAMES) == {"mixed", "vehicles", "vru_heavy"}
    for flag, value in (("--density", "5"), ("--density", "nan"), ("--agent-mix", "bikes")):
        bad = spiced("data", "generate", tmp_path / "bad", "--n", "2", flag, value)
        assert_clean_error(bad, flag)
        assert not (tmp_path / "bad").exists()


def test_cli_generates_an_older_version_scene_for_scene(tmp_path):
    """`--generator-version 1` makes the store the version-1 generator makes (the families of
    version 1, the same content digest as the API's), and says so in its JSON."""
    proc = spiced("data", "generate", tmp_path / "v1", "--n", "4", "--seed", "2",
                  "--generator-version", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["version"] == 1 and out["families"] == ["straight", "four_way", "t_junction"]
    assert out["density"] is None and out["geometry_spread"] is None
    generate_store(tmp_path / "api", n=4, seed=2, version=1)
    digests = {ScenarioStore(tmp_path / name).content_digest() for name in ("v1", "api")}
    assert len(digests) == 1
    assert_clean_error(spiced("data", "generate", tmp_path / "v9", "--generator-version", "9"),
                       "--generator-version")
