"""Specs: frozen, unknown fields refused, loadable from TOML/YAML/JSON, stable hashes."""

from __future__ import annotations

import pydantic
import pytest

from experiments.pipeline.specs import (
    BCSpec,
    EvalSpec,
    ExpertEvalSpec,
    PPOSpec,
    RealismSpec,
    SpecError,
    load_spec,
    ppo_preset,
    resolve_device,
    spec_hash,
)
from experiments.stages import EvalStage


def test_every_field_is_described():
    for cls in (BCSpec, PPOSpec, EvalSpec, ExpertEvalSpec, RealismSpec):
        for name, info in cls.model_fields.items():
            assert info.description, f"{cls.__name__}.{name} has no description"


def test_an_eval_stage_names_the_evaluation_it_runs():
    expert = EvalStage(mode="expert-continuous", split="val", limit=3).expert_spec()
    assert expert == ExpertEvalSpec(mode="expert-continuous", split="val", limit=3)
    policy = EvalStage(mode="idm", rollouts=2, collision="stop").eval_spec()
    assert (policy.mode, policy.rollouts, policy.collision, policy.sdc_scenes_only) == (
        "idm", 2, "stop", True)


def test_specs_are_frozen_and_strict():
    spec = BCSpec()
    with pytest.raises(pydantic.ValidationError):
        spec.seed = 3
    with pytest.raises(SpecError, match="learning_rte"):
        ppo_preset("cpu", learning_rte=1.0)
    with pytest.raises(SpecError, match="co_players"):
        ppo_preset("cpu", co_players="everyone")
    with pytest.raises(SpecError, match="unknown PPO preset 'gpu'"):
        ppo_preset("gpu")


def test_presets():
    paper = ppo_preset("paper")
    assert paper.batch_size == 524_288 and paper.minibatch_size == 32_768
    assert paper.learning_rate == 4.26e-3 and paper.entropy_coef == 0.001
    assert paper.value_coef == 2.0 and paper.gae_lambda == 0.95 and paper.update_epochs == 1
    assert ppo_preset("cpu", kl_coef=0.075).kl_coef == 0.075


@pytest.mark.parametrize("name, text", [
    ("s.toml", "kl_coef = 0.075\nseed = 4\nco_players = 'human-replay'\n"),
    ("s.yaml", "kl_coef: 0.075\nseed: 4\nco_players: human-replay\n"),
    ("s.json", '{"kl_coef": 0.075, "seed": 4, "co_players": "human-replay"}'),
])
def test_load_from_files(tmp_path, name, text):
    (tmp_path / name).write_text(text)
    spec = load_spec(tmp_path / name, PPOSpec)
    assert (spec.kl_coef, spec.seed, spec.co_players) == (0.075, 4, "human-replay")


def test_bad_spec_files(tmp_path):
    with pytest.raises(SpecError, match="does not exist"):
        load_spec(tmp_path / "none.toml", PPOSpec)
    (tmp_path / "bad.toml").write_text("kl_coef = [")
    with pytest.raises(SpecError, match="cannot parse spec"):
        load_spec(tmp_path / "bad.toml", PPOSpec)
    (tmp_path / "bad.yaml").write_text("a: [1, 2\n")
    with pytest.raises(SpecError, match="cannot parse spec"):
        load_spec(tmp_path / "bad.yaml", PPOSpec)
    (tmp_path / "neg.toml").write_text("kl_coef = -1.0\n")
    with pytest.raises(SpecError, match="kl_coef"):
        load_spec(tmp_path / "neg.toml", PPOSpec)


def test_spec_hash_is_stable_and_sensitive():
    a, b = PPOSpec(seed=1, kl_coef=0.075), PPOSpec(kl_coef=0.075, seed=1)
    assert spec_hash(a) == spec_hash(b) and len(spec_hash(a)) == 16
    assert spec_hash(a) != spec_hash(PPOSpec(seed=2, kl_coef=0.075))
    assert spec_hash(BCSpec()) != spec_hash(PPOSpec())


def test_resolve_device():
    import torch

    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(SpecError, match="CUDA is not available"):
            resolve_device("cuda")
