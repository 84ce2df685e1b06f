"""experiments.pipeline.vocabulary: the shared choices, and where the simulator spells the same word
(sim/ cannot import experiments/), that both list the same choices."""

from __future__ import annotations

from typing import get_args

from experiments.pipeline import vocabulary as v
from sim.core.events import EventBehaviour as SimEventBehaviour


def test_the_simulators_event_behaviours_are_the_trainers_and_evaluations():
    assert set(get_args(SimEventBehaviour)) == set(get_args(v.EventBehaviour))


def test_every_eval_mode_is_a_policy_mode_or_an_expert_replay():
    assert get_args(v.AnyEvalMode) == v.EVAL_MODES + v.EXPERT_MODES
    assert set(v.SDC_MODES) < set(v.EVAL_MODES)
    assert not set(v.EVAL_MODES) & set(v.EXPERT_MODES)


def test_the_words_that_name_policies_are_no_eval_mode_or_split():
    words = {v.RANDOM_POLICY, *v.REALISM_BASELINES}
    assert len(words) == 3
    assert not words & {*get_args(v.Split), *v.EVAL_MODES}
