"""The cost model (sweeps/costs.py): PPO rates per kind measured from a sweep's own finished
stages, the last attempt of a resumed stage, BC and realism stages by hand-worked numbers."""

from __future__ import annotations

import pytest

from sweeps.costs import ASSUMED_TRAIN_RATE, _bc_seconds, plan_cost, train_rates


def test_cost_estimate_rates_per_ppo_kind_count_only_the_last_attempt_of_a_resumed_stage():
    """The measured rates behind `--plan`'s hours: lambda 0 and anchored stages apart (they
    differ 2-3x on CPU), a resumed stage timed on the steps of its last attempt only, and the
    assumed rate for a kind with no finished stage."""
    from types import SimpleNamespace


    def ppo(kl_coef, share=0.0):
        return SimpleNamespace(kind="ppo", spec=SimpleNamespace(
            ppo=SimpleNamespace(kl_coef=kl_coef, anchor_co_player_share=share, network="cpu")))

    def done(steps, updates, resumed, seconds):
        return {"duration_s": seconds, "metrics": {"global_step": steps, "updates": updates,
                                                   "resumed_from_update": resumed}}

    stages = {"a": ppo(0.0), "b": ppo(0.0), "c": ppo(0.0), "d": ppo(0.075)}
    records = {"a": done(1000, 10, None, 10.0),     # 100 steps/s
               "b": done(1000, 10, 5, 1.0),         # resumed at 5 of 10: 500 steps in 1 s
               "c": done(1000, 10, 10, 0.5),        # resumed after its last update: no rate
               "d": None}                           # not finished
    plan = SimpleNamespace(stages=stages)
    ledger = SimpleNamespace(done_record=records.get)
    rates = train_rates(plan, ledger)
    assert rates["lambda 0"] == (pytest.approx(300.0), True)   # median of 100 and 500
    assert rates["anchored"] == (ASSUMED_TRAIN_RATE["cpu"]["anchored"], False)
    # Anchor-driven co-players run the anchor at lambda 0 too: an anchored stage.
    stages["e"], records["e"] = ppo(0.0, share=0.5), done(1000, 10, None, 5.0)
    assert train_rates(plan, ledger)["anchored"] == (pytest.approx(200.0), True)


def test_cost_estimate_of_a_bc_stage_from_its_demonstrations_budget():
    """A BC stage costs 180 s plus rows x max_epochs at 1,600 row-epochs/s; rows are 600 per
    minute (10 Hz) or 90 per scenario of a scenario budget."""
    from types import SimpleNamespace


    def node(spec, inputs=None):
        return SimpleNamespace(spec=spec, inputs=inputs or {})

    plan = SimpleNamespace(stages={
        "m30": node(SimpleNamespace(minutes=30.0, scenarios=None)),
        "s10": node(SimpleNamespace(minutes=None, scenarios=10))})
    bc = SimpleNamespace(bc=SimpleNamespace(max_epochs=20))
    assert _bc_seconds(plan, node(bc, {"demos": "m30"})) == pytest.approx(180 + 18_000 * 20 / 1600)
    assert _bc_seconds(plan, node(bc, {"demos": "s10"})) == pytest.approx(180 + 900 * 20 / 1600)


def test_cost_estimate_counts_bc_and_realism_stages_not_yet_done():
    """Hours by hand: a BC stage on 10 minutes (180 + 6,000 x 20 / 1,600 = 255 s) and a
    realism stage of 10 scenes x 32 rollouts (320 x 0.0625 = 20 s) still to run; the done
    realism stage costs nothing."""
    from types import SimpleNamespace


    def node(kind, spec, inputs=None):
        return SimpleNamespace(kind=kind, spec=spec, inputs=inputs or {})

    realism = SimpleNamespace(limit=10, rollouts=32)
    stages = {"demos": node("demos", SimpleNamespace(minutes=10.0, scenarios=None)),
              "bc": node("bc", SimpleNamespace(bc=SimpleNamespace(max_epochs=20)),
                         {"demos": "demos"}),
              "realism": node("realism", realism), "realism-done": node("realism", realism)}
    plan = SimpleNamespace(stages=stages, order=lambda: list(stages))
    ledger = SimpleNamespace(status=lambda k: "done" if k in ("demos", "realism-done")
                             else "missing", done_record=lambda k: None,
                             progress=lambda k: None, remote=False)
    cost = plan_cost(plan, ledger, facts_test=50, agents_per_scenario=10.0)
    assert cost["to_run"] == 2
    assert cost["bc_hours"] == round(255 / 3600, 3)
    assert cost["realism_hours"] == round(20 / 3600, 3)
    assert cost["hours_serial"] == round(275 / 3600, 3)
