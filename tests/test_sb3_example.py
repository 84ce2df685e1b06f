"""examples/sb3_ppo.py: a smoke run in the default suite (seconds), and the full run on every
store seed x training seed of the README's measurement (slow, a few minutes each). Skipped where
stable-baselines3 (optional group [sb3]) is not installed."""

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
MEASURED = [f"{policy} policy, {scenes} scenes: goal rate " for policy in ("random", "trained")
            for scenes in ("train", "held-out")]


def _run(store: Path, *args: str, timeout: int) -> dict:
    proc = subprocess.run([sys.executable, str(EXAMPLE), str(store), *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    print(proc.stdout)  # the measurements, with -s
    lines = proc.stdout.splitlines()
    for line, start in zip(lines, MEASURED, strict=False):
        assert line.startswith(start), (line, start)
    return json.loads(lines[-1].removeprefix("summary "))


def test_sb3_example_smoke_run(tmp_path):
    generate_store(tmp_path / "scenes", n=8, seed=0)
    summary = _run(tmp_path / "scenes", "--total-timesteps", "128", "--n-envs", "2",
                   "--n-steps", "64", "--batch-size", "64", "--episode-steps", "8",
                   "--eval-episodes", "3", timeout=300)
    assert summary["total_timesteps"] == 128 and summary["held_out_scenes"] > 0
    for name in ("random_train", "random_held_out", "trained_train", "trained_held_out"):
        m = summary[name]
        low, high = m["interval"]
        assert m["episodes"] == 3 and 0.0 <= low <= m["goal_rate"] <= high <= 1.0, m


@pytest.mark.slow
@pytest.mark.parametrize("train_seed", [0, 1])
@pytest.mark.parametrize("store_seed", [0, 3, 7])
def test_sb3_example_beats_a_random_policy(tmp_path, store_seed, train_seed):
    generate_store(tmp_path / "scenes", n=40, seed=store_seed)
    summary = _run(tmp_path / "scenes", "--seed", str(train_seed), timeout=3000)
    # On the train scenes, the trained policy's Wilson interval lies above the random policy's.
    assert (summary["trained_train"]["interval"][0]
            > summary["random_train"]["interval"][1]), summary
