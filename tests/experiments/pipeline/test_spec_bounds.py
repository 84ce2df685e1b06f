"""Spec, stage and scale fields are finite and within experiments.pipeline.limits: a value that
would overflow a seed, exhaust memory or train on NaN is refused by the model, in one line
naming the field (or the flag that set it), wherever the spec comes from (a flag, a spec or
scale file, a stored plan)."""

from __future__ import annotations

import math

import pytest

from experiments.pipeline import limits
from experiments.pipeline.specs import (
    BCSpec,
    EvalSpec,
    PPOSpec,
    RealismSpec,
    SpecError,
    build_spec,
    load_spec,
)
from experiments.stages import DemosStage, EvalStage, InteractiveStage, RealismStage
from sweeps.paper import SCALES, ScaleSpec

INF, NAN = math.inf, math.nan

REFUSED = [
    (BCSpec, "seed", -1), (BCSpec, "seed", 2**32), (BCSpec, "learning_rate", NAN),
    (BCSpec, "learning_rate", INF), (BCSpec, "width", 10**9),
    (PPOSpec, "seed", -1), (PPOSpec, "seed", 10**23), (PPOSpec, "kl_coef", INF),
    (PPOSpec, "kl_coef", NAN), (PPOSpec, "num_agents", 10**11),
    (PPOSpec, "total_steps", 10**20), (PPOSpec, "episode_steps", 10**14),
    (PPOSpec, "torch_threads", 100_000), (PPOSpec, "adam_betas", (0.9, NAN)),
    (PPOSpec, "adam_betas", (0.9, 1.0)), (PPOSpec, "entropy_coef", INF),
    (PPOSpec, "max_grad_norm", INF), (PPOSpec, "clip_coef", NAN),
    (EvalSpec, "seed", -1), (EvalSpec, "episode_steps", 10**14), (EvalSpec, "rollouts", 10**11),
    (RealismSpec, "seed", -1), (RealismSpec, "rollouts", 10**11),
    (DemosStage, "minutes", INF), (DemosStage, "minutes", 10**300),
    (EvalStage, "seed", -1), (EvalStage, "episode_steps", 10**14),
    (InteractiveStage, "window_s", INF), (RealismStage, "rollouts", 10**11),
]
REQUIRED = {EvalStage: {"mode": "self-play"}, InteractiveStage: {"top": 4}}


@pytest.mark.parametrize(("cls", "field", "value"), REFUSED,
                         ids=lambda v: getattr(v, "__name__", str(v)))
def test_an_out_of_range_field_is_refused_naming_it(cls, field, value):
    with pytest.raises(SpecError, match=rf"{field}(\.\d)?: "):
        build_spec(cls, {**REQUIRED.get(cls, {}), field: value})


def test_a_refused_value_is_named_by_its_flag():
    with pytest.raises(SpecError, match=r"^--kl-coef inf: Input should be a finite number"):
        build_spec(PPOSpec, {"kl_coef": INF}, {"kl_coef": "--kl-coef"})


def test_the_bounds_keep_every_value_the_scales_and_presets_use():
    top = {"seed": limits.SEED_MAX, "num_agents": limits.AGENTS_MAX,
           "episode_steps": limits.EPISODE_STEPS_MAX, "kl_coef": limits.LOSS_WEIGHT_MAX,
           "torch_threads": limits.THREAD_POOL_MAX}
    assert build_spec(PPOSpec, top).seed == 2**32 - 1
    for scale in SCALES.values():
        assert ScaleSpec(**scale.model_dump()) == scale


@pytest.mark.parametrize(("suffix", "value"), [
    (".yaml", INF), (".json", "Infinity"), (".json", "NaN"), (".json", "1e400")])
def test_a_scale_file_with_an_infinite_budget_is_refused(tmp_path, suffix, value):
    """A scale file (`sweep --scale FILE`) holding the smoke scale with one budget made
    infinite or NaN: refused by its field, not an OverflowError while planning."""
    import json

    import yaml

    fields = SCALES["smoke"].model_dump(mode="json")
    path = tmp_path / f"scale{suffix}"
    if suffix == ".yaml":
        path.write_text(yaml.safe_dump({**fields, "reference_minutes": value}))
    else:
        path.write_text(json.dumps({**fields, "reference_minutes": "@"}).replace('"@"', value))
    with pytest.raises(SpecError, match="reference_minutes: Input should be a finite number"):
        load_spec(path, ScaleSpec)
