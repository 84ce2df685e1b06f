"""Logged kinematics by hand on a two-car platoon, the family of a scene, and the figure's
command line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim.data.kinematics import HEADWAY_STRIDE, family_of, scene_kinematics
from sim.data.scenario import AgentType, Scenario, last_valid_positions
from sim.data.store import ScenarioStore
from sim.generator import generate_store
from tests.cli_helpers import spiced


def _platoon(gap_m: float = 20.0, speed_mps: float = 10.0, steps: int = 11) -> Scenario:
    """Two 4 m cars heading east at `speed_mps`, the leader `gap_m` centre to centre ahead,
    and a pedestrian beside them (not a vehicle: left out)."""
    t = np.arange(steps) * 0.1
    x = np.stack([speed_mps * t, gap_m + speed_mps * t, np.zeros(steps)]).astype(np.float32)
    y = np.stack([np.zeros(steps), np.zeros(steps), np.full(steps, 5.0)]).astype(np.float32)
    zeros = np.zeros((3, steps), np.float32)
    vx = np.stack([np.full(steps, speed_mps), np.full(steps, speed_mps),
                   np.zeros(steps)]).astype(np.float32)
    valid = np.ones((3, steps), bool)
    return Scenario(
        scenario_id="platoon", source="womd", x=x, y=y, z=zeros, heading=zeros, vx=vx,
        vy=zeros, valid=valid, length=np.full(3, 4.0, np.float32),
        width=np.full(3, 2.0, np.float32), height=np.full(3, 1.5, np.float32),
        agent_type=np.array([AgentType.VEHICLE, AgentType.VEHICLE, AgentType.PEDESTRIAN],
                            np.int8),
        agent_id=np.arange(3, dtype=np.int64), goal=last_valid_positions(x, y, valid),
        current_time_index=min(10, steps - 1))


def test_a_platoon_by_hand():
    """Speeds 10 m/s (2 cars x 11 steps), accelerations 0 (2 x 10 pairs). Headway: the
    follower only (nobody is ahead of the leader), at steps 0, 5, 10 (stride 5): bumper gap
    20 - (4 + 4) / 2 = 16 m over 10 m/s = 1.6 s."""
    k = scene_kinematics(_platoon())
    assert k["speed_mps"] == pytest.approx(np.full(22, 10.0))
    assert k["accel_mps2"] == pytest.approx(np.zeros(20), abs=1e-4)
    assert HEADWAY_STRIDE == 5
    assert k["headway_s"] == pytest.approx([1.6, 1.6, 1.6])


def test_a_standing_follower_and_a_leader_out_of_range_give_no_headway():
    assert scene_kinematics(_platoon(speed_mps=0.5))["headway_s"].size == 0
    assert scene_kinematics(_platoon(gap_m=80.0))["headway_s"].size == 0


def test_family_of_generated_and_real_scenes(tmp_path):
    generate_store(tmp_path / "store", n=2, seed=0, families=["four_way"])
    scenes = [s for split in ("train", "val", "test")
              for s in ScenarioStore(tmp_path / "store").read_split(split)]
    assert {family_of(s) for s in scenes} == {"four_way"}
    assert family_of(_platoon()) == "real"


def test_cli_writes_the_figure_and_its_summary(tmp_path):
    generate_store(tmp_path / "store", n=6, seed=1, families=["straight", "t_junction"])
    proc = spiced("report", "kinematics", tmp_path / "store", "--out", tmp_path / "k.png",
                  "--json")
    assert proc.returncode == 0, proc.stderr
    groups = json.loads(proc.stdout)["groups"]
    assert set(groups) <= {"straight", "t_junction"} and groups
    assert all(q["speed_mps"]["p5"] <= q["speed_mps"]["median"] <= q["speed_mps"]["p95"]
               for q in groups.values())
    assert (tmp_path / "k.png").stat().st_size > 0
    again = spiced("report", "kinematics", tmp_path / "store", "--out", tmp_path / "k.png")
    assert again.returncode == 1 and "exists" in again.stderr
