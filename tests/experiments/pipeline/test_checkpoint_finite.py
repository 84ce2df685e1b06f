"""A checkpoint whose weights hold NaN or infinity (a diverged run) is refused wherever it is
loaded: as a checkpoint, as a PPO anchor (`train rl --anchor`, which otherwise trained on NaN
KL), as a policy to evaluate; one line naming the file and the weights, nothing written."""

from __future__ import annotations

import pytest
import torch

from experiments.pipeline.checkpoints import CheckpointError, load_checkpoint
from experiments.training.bc import load_anchor
from tests.cli_helpers import assert_clean_error, spiced, tree_digest
from tests.eval_fixtures import untrained_bc, untrained_ppo
from tests.sim_fixtures import write_traffic_store


def _poison(path, value: float):
    """Set one weight of a checkpoint file to `value`; -> the weight's name."""
    payload = torch.load(path, map_location="cpu", weights_only=True)
    name = next(k for k, v in payload["state_dict"].items() if v.is_floating_point())
    payload["state_dict"][name].view(-1)[0] = value
    torch.save(payload, path)
    return name


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("finite_checkpoints")
    write_traffic_store(root / "store", 2, "fc")
    untrained_bc(root / "bc.pt")
    untrained_ppo(root / "ppo.pt")
    names = {"bc": _poison(root / "bc.pt", float("nan")),
             "ppo": _poison(root / "ppo.pt", float("inf"))}
    return root, names


def test_a_checkpoint_with_nan_or_inf_weights_is_refused_naming_them(world):
    root, names = world
    for kind in ("bc", "ppo"):
        with pytest.raises(CheckpointError, match="NaN or infinite") as caught:
            load_checkpoint(root / f"{kind}.pt")
        assert str(root / f"{kind}.pt") in str(caught.value)
        assert names[kind] in str(caught.value)
    with pytest.raises(CheckpointError, match="NaN or infinite"):
        load_anchor(root / "bc.pt")


def test_a_finite_checkpoint_still_loads(tmp_path):
    ckpt = load_checkpoint(untrained_bc(tmp_path / "bc.pt"), kind="bc")
    assert all(torch.isfinite(v).all() for v in ckpt.state_dict.values()
               if v.is_floating_point())


@pytest.mark.parametrize("argv", [
    ("train", "rl", "{root}/store", "--anchor", "{root}/bc.pt", "--kl-coef", "0.075",
     "--out", "{root}/run", "--agents", "8"),
    ("eval", "{root}/ppo.pt", "{root}/store", "--split", "train"),
], ids=["rl-anchor", "eval-policy"])
def test_the_cli_refuses_it_in_one_line_and_writes_nothing(world, argv):
    root, _ = world
    before = tree_digest(root)
    proc = spiced(*(arg.format(root=root) for arg in argv), timeout_s=180)
    assert_clean_error(proc, "NaN or infinite")
    assert tree_digest(root) == before
    assert not (root / "run").exists()
