"""`spiced eval policy --scenes either-way`: made scenes instead of the store's split, and the
driving-side summary in the JSON output."""

from __future__ import annotations

import json

from sim.data.store import write_store
from sim.generator import generate_scenarios
from tests.cli_helpers import spiced


def test_eval_on_either_way_scenes_reports_the_driving_side(tmp_path):
    store = tmp_path / "store"
    write_store(generate_scenarios(2, seed=1, families=["straight"]), store,
                fractions=(0.0, 0.0, 1.0))
    proc = spiced("eval", "policy", "random", store, "--mode", "self-play", "--scenes",
                  "either-way", "--limit", "3", "--rollouts", "2", "--json")
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    assert result["scenes"] == "either-way" and result["scenarios"] == 3
    assert len(result["driving_side"]["shares"]) == 6
    plain = json.loads(spiced("eval", "policy", "random", store, "--mode", "self-play",
                              "--json").stdout)
    assert "driving_side" not in plain and plain["scenarios"] == 2
