"""`spiced render rollout`: a video of one simulated episode (MP4 or GIF)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from experiments.pipeline import limits
from experiments.pipeline.vocabulary import EvalMode
from sim.data.store_places import refuse_overlapping_output
from spiced_cli.options import (
    InferenceThreads,
    JsonFlag,
    Overwrite,
    SceneIdOpt,
    SceneIndexOpt,
    StorePath,
    check_output,
    count_option,
    one_scenario,
    pick_scenario,
    print_json,
    require_exists,
    seed_option,
)
from spiced_cli.progress import progress_bar, status

render_app = typer.Typer(help="Videos of simulated episodes.", no_args_is_help=True)

MODE_HELP = ("Who the policy drives (ignored for 'log'). self-play: every agent; human-replay: "
             "the SDC, the others replay the log; idm: the SDC, the others keep their logged "
             "paths with IDM car-following speed control.")


@render_app.command("rollout")
def render_rollout(
    policy: Annotated[str, typer.Argument(
        help="BC or PPO checkpoint ('random': uniform bins), or 'log' to replay the log.")],
    store: StorePath,
    out: Annotated[Path, typer.Option("--out", help="Video file: .mp4 or .gif.")],
    scenario: SceneIdOpt = None,
    index: SceneIndexOpt = None,
    mode: Annotated[EvalMode, typer.Option(
        "--mode", help=MODE_HELP)] = "self-play",
    episode_steps: Annotated[int | None, count_option(
        "--episode-steps", "Steps to simulate (default: to the end of the log).",
        high=limits.EPISODE_STEPS_MAX)] = None,
    seed: Annotated[int, seed_option("Seed of the policy's action sampling.")] = 0,
    deterministic: Annotated[bool, typer.Option(
        "--deterministic", metavar="", help="Most likely bins instead of sampling.")] = False,
    threads: InferenceThreads = 1,
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Animate one episode: policy agents and co-players in distinct colours, collisions and
    off-road events highlighted, goals marked, a clock."""
    one_scenario(scenario, index)
    inputs = [store] + ([Path(policy)] if policy not in ("log", "random") else [])
    refuse_overlapping_output(out, inputs, "--out")
    check_output(out, overwrite=overwrite, flag="--out", inputs=inputs)
    from experiments.evaluation.videos import video_episode
    from sim.render_rollout import check_video_path, render_rollout_video

    check_video_path(out)
    if policy not in ("log", "random"):
        require_exists(Path(policy), "checkpoint")
    s = pick_scenario(store, scenario, index)
    with status(f"simulating {s.scenario_id}", quiet=json_output):
        rollout, driven = video_episode(policy, s, mode, seed, episode_steps, deterministic,
                                        threads)
    frames = rollout.steps + 1
    with progress_bar("rendering", quiet=json_output, total=frames) as on_frame:
        render_rollout_video(s, rollout, driven, out, on_frame=on_frame)
    if json_output:
        print_json({"out": str(out), "scenario_id": s.scenario_id, "frames": frames,
                    "seconds_simulated": frames / 10})
        return
    print(f"wrote {out} ({frames} frames, {frames / 10:.1f} s)")
