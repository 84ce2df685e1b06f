"""The convention-switch grid: does unregularised self-play settle on a driving side at random
per seed, and does an anchor fitted on right-hand human driving pull it to the right?

Why scenes of the generator's either-way family (`sim.generator.either_way`) and not the
store's, or the store's mirror: in every store scene the lanes, the starts and the goals put
each agent on one side (right-hand scenes on the right, their mirror on the left), so a policy
trained there drives on the side the scene gives it and no convention is left to choose. On an
either-way road nothing does: no lanes, every start and goal on the centre line, opposing
traffic meeting halfway, logs that keep right in half the scenes and left in the other half,
road edges drawn in both directions (a segment's direction is observed). The family is its own
mirror image across the centre line, so a side that a policy settles on there is its own
convention: lambda 0 has no reason in the scenes to prefer one. A scene transform of the store's
scenes would still carry their lanes. So PPO trains on either-way scenes made from the
training seed (`PPOSpec.training_scenes`), while the anchor is the reference anchor fitted on
the store's (right-hand) demonstrations, the same stages as the paper grids' reference anchor.

Cells: lambda in {0, kl_coef with the reference anchor} x seeds, each a PPO stage on
`convention_train_scenes` either-way training scenes, evaluated
- in self-play on `convention_eval_scenes` held-out either-way scenes (the test seed), which
  adds the driving-side measure: the right-side share of each episode (`sim.core.driving_side`,
  distance driven right of the centre line while passing oncoming traffic);
- in human-replay on the store's right-hand test scenes: the at-fault rate beside it.

Scale values (`ScaleSpec.convention_*`): smoke 16 training / 4 held-out scenes (plumbing);
small 200 / 100: either-way scenes hold 2-4 vehicles, so 200 scenes fill the cpu preset's 512
agents about once over, and 100 held-out scenes x 2 rollouts give 200 episodes, a per-seed
interval of about +-7 points where episode shares are 0 or 1 at even odds; paper 2000 / 1000.
"""

from __future__ import annotations

from collections.abc import Sequence

from experiments.pipeline.specs import PPOSpec, build_spec
from experiments.reports.beyond_convention import HUMAN_REPLAY_ROLE, SIDE_ROLE
from experiments.stages import EvalStage, PPOStage
from sweeps.grids import format_number
from sweeps.paper import Cells


def convention_switch(cells: Cells, seeds: Sequence[int]) -> None:
    """lambda 0 and kl_coef (reference anchor) x seeds, trained and measured on either-way
    scenes, and evaluated in human-replay on the store's test scenes."""
    scale = cells.scale
    lam, ref = scale.kl_coef, scale.reference_minutes
    for seed in seeds:
        for kl in (0.0, lam):
            ppo = build_spec(PPOSpec, {**scale.ppo.model_dump(), "kl_coef": kl, "seed": seed,
                                       "training_scenes": "either-way",
                                       "train_scenarios": scale.convention_train_scenes})
            anchored = kl > 0
            stages = cells.anchor(ref, seed) if anchored else {}
            stages.update(_trained(cells, ppo, stages.get("bc")))
            label = f"anchor={format_number(ref)}m" if anchored else "anchor=none"
            params = {"anchor_minutes": ref if anchored else None, "kl_coef": kl, "seed": seed,
                      "train_scenarios": ppo.train_scenarios, "co_players": ppo.co_players,
                      "training_scenes": ppo.training_scenes}
            cells.b.cell(f"convention/kl={format_number(kl)}/{label}/seed={seed}", params,
                         stages)


def _trained(cells: Cells, ppo: PPOSpec, bc: str | None) -> dict[str, str]:
    scale, b = cells.scale, cells.b
    policy = b.stage(PPOStage(ppo=ppo), anchor=bc)
    side = b.stage(EvalStage(mode="self-play", scenes="either-way",
                             limit=scale.convention_eval_scenes, rollouts=scale.eval_rollouts,
                             episode_steps=ppo.episode_steps), policy=policy, anchor=bc)
    replay = b.stage(EvalStage(mode="human-replay", limit=scale.eval_limit,
                               rollouts=scale.eval_rollouts), policy=policy, anchor=bc)
    return {"ppo": policy, SIDE_ROLE: side, HUMAN_REPLAY_ROLE: replay}
