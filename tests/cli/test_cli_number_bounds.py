"""Numbers the CLI refuses before any work: every number option has a range (experiments.
pipeline.limits) that keeps it finite and within what the machine can hold, and a value outside
it is one `error:` line naming the flag and the command as typed, with nothing written. Each
case below once overflowed numpy or torch, exhausted memory, crashed torch's thread pool,
failed inside Ray or trained on NaN with exit 0."""

from __future__ import annotations

import json

import pytest
import typer

from experiments.pipeline import limits
from spiced_cli.app import app
from tests.cli_helpers import assert_clean_error, spiced, tree_digest
from tests.eval_fixtures import untrained_bc, untrained_ppo
from tests.sim_fixtures import write_traffic_store


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("number_bounds")
    write_traffic_store(root / "store", 2, "nb")
    untrained_ppo(root / "ppo.pt")
    untrained_bc(root / "bc.pt")
    return root


def _number_options(command, path):
    """(command path, flag, min, max) of every int or float option under `command`."""
    for name, sub in getattr(command, "commands", {}).items():
        yield from _number_options(sub, [*path, name])
    for param in getattr(command, "params", []):
        descriptor = getattr(param, "type_descriptor", None)
        if descriptor is not None and descriptor.annotation in (int, float):
            yield " ".join(path), param.opts[0], param.min, param.max


def test_every_number_option_has_both_bounds():
    """Typer's ranges let NaN and infinity through a float with one bound, and any int without
    an upper one: every number option states both (the seeds from 0 to 2**32 - 1)."""
    options = list(_number_options(typer.main.get_command(app), ["spiced"]))
    assert len(options) > 40
    unbounded = [row for row in options if row[2] is None or row[3] is None]
    assert not unbounded, unbounded
    seeds = {row[0]: (row[2], row[3]) for row in options if row[1] == "--seed"}
    assert set(seeds) >= {"spiced eval policy", "spiced eval realism", "spiced train rl",
                          "spiced train bc", "spiced render rollout", "spiced data generate"}
    assert set(seeds.values()) == {(0, 2**32 - 1)}
    threads = {row[3] for row in options if row[1] == "--threads"}
    assert threads == {limits.THREADS_MAX}


BIG = str(10**23)


def _cases():
    """(id, argv with {root} placeholders, fragments of the error line)."""
    ev = ("eval", "{root}/ppo.pt", "{root}/store", "--split", "train")
    rl = ("train", "rl", "{root}/store", "--out", "{root}/run")
    re = ("eval", "realism", "--scenarios", "{root}/store", "--policy", "log")
    render = ("render", "rollout", "log", "{root}/store", "--index", "0",
              "--out", "{root}/a.gif")
    sweep = ("sweep", "kl-coef", "{root}/store", "--out", "{root}/sweep")
    return [
        ("eval-seed-negative", (*ev, "--seed", "-1"), ("spiced eval:", "--seed")),
        ("eval-seed-huge", (*ev, "--seed", BIG), ("--seed",)),
        ("rl-seed-negative", (*rl, "--seed", "-1"), ("spiced train rl:", "--seed")),
        ("rl-seed-huge", (*rl, "--seed", BIG), ("--seed",)),
        ("render-seed-negative", (*render, "--seed", "-1"), ("spiced render rollout:", "--seed")),
        ("eval-episode-steps", (*ev, "--episode-steps", str(10**14)), ("--episode-steps",)),
        ("realism-rollouts", (*re, "--rollouts", str(10**11)), ("--rollouts",)),
        ("rl-agents", (*rl, "--agents", str(10**11)), ("--agents",)),
        ("eval-threads", (*ev, "--threads", "100000"), ("--threads",)),
        ("demos-minutes-inf", ("demos", "extract", "{root}/store", "{root}/d", "--minutes",
                               "inf"), ("--minutes",)),
        ("demos-minutes-nan", ("demos", "extract", "{root}/store", "{root}/d", "--minutes",
                               "nan"), ("--minutes",)),
        ("rl-kl-coef-inf", (*rl, "--kl-coef", "inf"), ("--kl-coef",)),
        ("rl-kl-coef-nan", (*rl, "--kl-coef", "nan"), ("--kl-coef",)),
        ("bc-lr-nan", ("train", "bc", "{root}/store", "--out", "{root}/b.pt", "--lr", "nan"),
         ("--lr",)),
        ("replay-box-scale-inf", ("sim", "replay", "{root}/store", "--box-scale", "inf"),
         ("--box-scale",)),
        ("sweep-max-retries", (*sweep, "--max-retries", "2147483648"),
         ("spiced sweep kl-coef:", "--max-retries")),
        ("sweep-seeds-plan", (*sweep, "--seeds", "100000", "--plan"),
         ("spiced sweep kl-coef:", "--seeds", "1000")),
        ("sweep-run-seeds", ("sweep", "run", "kl-coef", "{root}/store", "--seeds", "0"),
         ("spiced sweep run:", "--seeds")),
    ]


@pytest.mark.parametrize("case", _cases(), ids=lambda case: case[0])
def test_a_number_out_of_range_is_one_line_and_writes_nothing(world, case):
    _, argv, fragments = case
    before = tree_digest(world)
    proc = spiced(*(arg.format(root=world) for arg in argv), timeout_s=120)
    assert_clean_error(proc, *fragments)
    assert tree_digest(world) == before
    assert sorted(p.name for p in world.iterdir()) == ["bc.pt", "ppo.pt", "store"]


@pytest.mark.parametrize("text", ["Infinity", "NaN", "1e400"])
def test_a_scale_file_with_an_infinite_budget_is_one_line(world, tmp_path, text):
    scale = {"name": "bad", "anchor_minutes": [1], "reference_minutes": "@", "bc": {},
             "map_train_scenarios": [4], "ppo": {}, "eval_limit": 2, "eval_rollouts": 1,
             "interactive_top": 4, "realism_limit": 1}
    path = tmp_path / "scale.json"
    path.write_text(json.dumps(scale).replace('"@"', text))
    proc = spiced("sweep", "kl-coef", world / "store", "--scale", path, "--plan",
                  "--out", tmp_path / "sweep", timeout_s=120)
    assert_clean_error(proc, "--scale", "reference_minutes")
    assert not (tmp_path / "sweep").exists()
