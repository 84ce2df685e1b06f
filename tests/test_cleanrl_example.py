"""examples/cleanrl_ppo.py learns. Its smoke run is in the default suite through the
README's block (tests/test_readme_interop.py); this is the full run on every store seed x
training seed of the README's measurement, a few minutes each."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim.generator import generate_store

ROOT = Path(__file__).resolve().parents[1]
# Final goal rate over the random policy's. The README's 6 runs (default settings) end 0.22 or
# more above it (0.26-0.37 against 0.016-0.031), twice this margin.
MARGIN = 0.1


@pytest.mark.slow
@pytest.mark.parametrize("train_seed", [0, 1])
@pytest.mark.parametrize("store_seed", [0, 3, 7])
def test_ppo_example_beats_a_random_policy(tmp_path, store_seed, train_seed):
    store = tmp_path / "scenes"
    generate_store(store, n=40, seed=store_seed)
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "cleanrl_ppo.py"), str(store),
                           "--seed", str(train_seed)], capture_output=True, text=True,
                          timeout=3000)
    assert proc.returncode == 0, proc.stderr[-2000:]
    print(proc.stdout)  # the curve, with -s
    summary = json.loads(proc.stdout.splitlines()[-1].removeprefix("summary "))
    # Over the last tenth of the run, against the random policy on the same env.
    assert summary["final_goal_rate"] > summary["random_goal_rate"] + MARGIN, summary
    assert summary["final_return"] > summary["random_return"], summary
