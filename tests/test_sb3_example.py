"""examples/sb3_ppo.py: a smoke run in the default suite (seconds), and the full run per store
seed (slow). Skipped where stable-baselines3 (optional group [sb3]) is not installed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim.generator import generate_store

pytest.importorskip("stable_baselines3",
                    reason="stable-baselines3 is not installed (optional group [sb3])")

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "sb3_ppo.py"


def _run(store: Path, *args: str, timeout: int) -> dict:
    proc = subprocess.run([sys.executable, str(EXAMPLE), str(store), *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    print(proc.stdout)  # the measurements, with -s
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("random policy: goal rate ")
    assert lines[1].startswith("trained policy: goal rate ")
    return json.loads(lines[-1].removeprefix("summary "))


def test_sb3_example_smoke_run(tmp_path):
    generate_store(tmp_path / "scenes", n=8, seed=0)
    summary = _run(tmp_path / "scenes", "--total-timesteps", "128", "--n-envs", "2",
                   "--n-steps", "64", "--episode-steps", "8", "--eval-episodes", "3", timeout=300)
    assert summary["total_timesteps"] == 128 and summary["held_out_scenes"] > 0
    for name in ("random", "trained"):
        low, high = summary[f"{name}_interval"]
        assert 0.0 <= low <= summary[f"{name}_goal_rate"] <= high <= 1.0


@pytest.mark.slow
@pytest.mark.parametrize("store_seed", [0, 3, 7])
def test_sb3_example_beats_a_random_policy_on_held_out_scenes(tmp_path, store_seed):
    generate_store(tmp_path / "scenes", n=40, seed=store_seed)
    summary = _run(tmp_path / "scenes", timeout=3000)
    # Above the random policy's interval on the held-out scenes.
    assert summary["trained_interval"][0] > summary["random_interval"][1], summary
