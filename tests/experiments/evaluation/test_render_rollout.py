"""`spiced render rollout`: videos with one frame per recorded state; bad paths refused."""

from __future__ import annotations

import numpy as np

from experiments.evaluation.videos import video_episode
from sim.render_rollout import render_rollout_video
from tests.cli_helpers import assert_clean_error, spiced, tree_digest
from tests.sim_fixtures import traffic_scene, write_traffic_store


def test_gif_has_one_frame_per_state_and_shows_events(tmp_path):
    from PIL import Image

    scene = traffic_scene(n_agents=4, scenario_id="video")
    rollout, policy = video_episode("random", scene, "self-play", seed=2, episode_steps=12)
    assert policy.sum() == 4 and rollout.steps == 12
    out = render_rollout_video(scene, rollout, policy, tmp_path / "v.gif")
    with Image.open(out) as im:
        assert im.n_frames == 13
        im.seek(12)
        last = np.asarray(im.convert("RGB"))
    assert last.shape[2] == 3 and len(np.unique(last.reshape(-1, 3), axis=0)) > 5
    assert [p.name for p in tmp_path.iterdir()] == ["v.gif"]


def test_mp4_through_the_cli(tmp_path):
    import imageio_ffmpeg

    store = write_traffic_store(tmp_path / "store", 2, "vid")
    out = tmp_path / "log.mp4"
    proc = spiced("render", "rollout", "log", store, "--index", 1, "--episode-steps", 20,
                  "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert imageio_ffmpeg.count_frames_and_secs(str(out)) == (21, 2.1)


def test_bad_video_requests(tmp_path):
    store = write_traffic_store(tmp_path / "store", 1, "badvid")
    before = tree_digest(tmp_path)
    assert_clean_error(spiced("render", "rollout", "log", store, "--index", 0,
                              "--out", tmp_path / "v.avi"), ".mp4 or .gif")
    assert_clean_error(spiced("render", "rollout", tmp_path / "none.pt", store, "--index", 0,
                              "--out", tmp_path / "v.gif"), "none.pt")
    assert tree_digest(tmp_path) == before
