"""Videos of one simulated episode: a matplotlib animation written as MP4 or GIF.

One frame per recorded state (S + 1 frames for S steps, 10 per second of simulated time).
Policy-driven agents and co-players (log or IDM) have distinct colours; an agent's box turns red
in the steps it is in a collision (a red outline after) and gets a thick orange edge while it
crosses a road edge (a thin orange outline after, once it has gone off-road); each policy
agent's goal (every agent's in a log replay) is a cross, and a reached goal turns green; a
clock and running counts sit in the title. MP4 goes through the ffmpeg binary of the
`imageio-ffmpeg` package (H.264, yuv420p), GIF through pillow. Written atomically: a
temporary name, then os.replace.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from sim.core.metrics import Rollout
from sim.data.scenario import RoadType, Scenario
from sim.errors import SpicedError
from sim.files import atomic_path
from sim.render import box_corners

VIDEO_SUFFIXES = (".mp4", ".gif")
POLICY_COLOR, CO_PLAYER_COLOR, SDC_EDGE = "tab:blue", "0.6", "black"
COLLISION_COLOR, OFFROAD_EDGE, GOAL_COLOR, GOAL_DONE_COLOR = "red", "orange", "tab:blue", "green"
FPS = 10


def check_video_path(out: str | Path) -> Path:
    """Refuse an output whose extension is not .mp4 or .gif, or whose directory is missing."""
    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        suffix = out.suffix or "(none)"
        raise SpicedError(f"{out}: videos are written as .mp4 or .gif, not {suffix}")
    if not out.parent.exists():
        raise SpicedError(f"directory {out.parent} does not exist")
    return out


class _Frames:
    """The static picture (roads, goals) and the artists that change per frame."""

    def __init__(self, scenario: Scenario, r: Rollout, policy: np.ndarray, dpi: int):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.patches import Polygon

        self.s, self.r, self.policy = scenario, r, policy
        # Goals and counts are the policy agents'; a log replay (no policy agent) shows all.
        self.counted = policy if policy.any() else np.ones_like(policy)
        self.fig, self.ax = plt.subplots(figsize=(7.2, 7.2), dpi=dpi)
        _draw_roads(self.ax, scenario)
        goals = np.asarray(scenario.goal)[self.counted]
        self.goals = self.ax.scatter(goals[:, 0], goals[:, 1], marker="x", s=40,
                                     c=[GOAL_COLOR] * len(goals), zorder=3, label="goal")
        self.boxes = [Polygon(np.zeros((4, 2)), closed=True, zorder=4 + int(policy[a]))
                      for a in range(scenario.num_agents)]
        for box in self.boxes:
            self.ax.add_patch(box)
        self.legend = self._legend()
        self._extent()
        self.title = self.ax.set_title(" ", fontsize=9)
        # Blitting: roads, axes and the legend are drawn once (text is most of a frame's cost);
        # each frame restores them and draws only what changes: goals under boxes, co-players
        # under policy agents, then the title.
        self.dynamic = [self.goals, *sorted(self.boxes, key=lambda b: b.get_zorder()),
                        self.title]
        for artist in self.dynamic:
            artist.set_animated(True)
        self.fig.canvas.draw()
        self.background = self.fig.canvas.copy_from_bbox(self.fig.bbox)

    def _legend(self):
        from matplotlib.patches import Patch

        handles = [Patch(color=POLICY_COLOR, label="policy"),
                   Patch(color=CO_PLAYER_COLOR, label="co-player"),
                   Patch(color=COLLISION_COLOR, label="collision"),
                   Patch(facecolor="white", edgecolor=OFFROAD_EDGE, lw=2, label="off-road"),
                   Patch(facecolor="white", edgecolor=SDC_EDGE, lw=1.5, label="SDC"),
                   self.goals]
        return self.ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.9)

    def _extent(self) -> None:
        r = self.r
        xy = np.stack([r.x[r.present], r.y[r.present]], 1)
        if xy.size == 0:
            xy = np.zeros((1, 2))
        centre = 0.5 * (xy.min(0) + xy.max(0))
        span = max(np.ptp(xy, axis=0).max() / 2 + 10, 30)
        self.ax.set_xlim(centre[0] - span, centre[0] + span)
        self.ax.set_ylim(centre[1] - span, centre[1] + span)
        self.ax.set_aspect("equal")
        self.ax.set_xlabel("x (m)")
        self.ax.set_ylabel("y (m)")

    def draw(self, t: int) -> np.ndarray:
        """Frame t as RGB uint8 [H, W, 3]."""
        s, r = self.s, self.r
        collisions = r.collision[1:t + 1].any(0) if t else np.zeros(s.num_agents, bool)
        offroads = r.offroad[1:t + 1].any(0) if t else np.zeros(s.num_agents, bool)
        reached = r.goal_reached[: t + 1].any(0)
        for a, box in enumerate(self.boxes):
            box.set_visible(bool(r.present[t, a]))
            if r.present[t, a]:
                box.set_xy(box_corners(r.x[t, a], r.y[t, a], r.heading[t, a], s.length[a],
                                       s.width[a]))
                self._style(box, a, t, bool(collisions[a]), bool(offroads[a]))
        self.goals.set_color([GOAL_DONE_COLOR if g else GOAL_COLOR
                              for g in reached[self.counted]])
        p, who = self.counted, "policy agents" if self.policy.any() else "all agents"
        self.title.set_text(f"{s.scenario_id}  t = {t * s.dt_s:4.1f} s   {who}: goal "
                            f"{int(reached[p].sum())}/{int(p.sum())}, collided "
                            f"{int(collisions[p].sum())}, off-road {int(offroads[p].sum())}")
        canvas = self.fig.canvas
        canvas.restore_region(self.background)
        for artist in self.dynamic:
            if artist.get_visible():
                self.fig.draw_artist(artist)
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def _style(self, box, a: int, t: int, collided_before: bool, off_before: bool) -> None:
        # Now: red face in a collision, thick orange edge while crossing a road edge. Before:
        # a red or orange outline stays on an agent that has collided or gone off-road.
        r = self.r
        now_collided, now_off = t > 0 and bool(r.collision[t, a]), t > 0 and bool(r.offroad[t, a])
        box.set_facecolor(COLLISION_COLOR if now_collided else (
            POLICY_COLOR if self.policy[a] else CO_PLAYER_COLOR))
        if now_off or off_before:
            box.set_edgecolor(OFFROAD_EDGE)
        elif collided_before:
            box.set_edgecolor(COLLISION_COLOR)
        else:
            box.set_edgecolor(SDC_EDGE if r.is_sdc[a] else "0.2")
        box.set_linewidth(3.0 if now_off else (1.5 if off_before or collided_before
                                               or r.is_sdc[a] else 0.5))

    def close(self) -> None:
        import matplotlib.pyplot as plt

        plt.close(self.fig)


def _draw_roads(ax, s: Scenario) -> None:
    styles = {RoadType.ROAD_EDGE: ("black", 1.2, "-"), RoadType.ROAD_LINE: ("goldenrod", 0.7, "--"),
              RoadType.LANE: ("silver", 0.5, ":"), RoadType.CROSSWALK: ("tab:purple", 0.7, "-")}
    for road_type, (color, lw, ls) in styles.items():
        for line in s.roads_of_type(road_type):
            ax.plot(line[:, 0], line[:, 1], color=color, lw=lw, ls=ls, zorder=1)


def render_rollout_video(scenario: Scenario, r: Rollout, policy: np.ndarray, out: str | Path,
                         dpi: int = 100,
                         on_frame: Callable[[int, int], None] | None = None) -> Path:
    """Animate a recorded one-scenario episode `r` (agents = the scenario's, in order);
    `policy` bool [N] marks the policy-driven agents. Returns the written path."""
    out = check_video_path(out)
    if r.x.shape[1] != scenario.num_agents or len(r.scenario_ids) != 1:
        raise SpicedError("a video shows one scenario's rollout")
    frames = _Frames(scenario, r, np.asarray(policy, bool), dpi)
    try:
        with atomic_path(out, suffix=out.suffix) as tmp:  # ffmpeg reads the format from it
            _write(tmp, _frame_images(frames, r.steps + 1, on_frame), out.suffix.lower())
    finally:
        frames.close()
    return out


def _frame_images(frames: _Frames, count: int, on_frame):
    for t in range(count):
        yield frames.draw(t)
        if on_frame is not None:
            on_frame(t + 1, count)


def _write(path: Path, images, suffix: str) -> None:
    if suffix == ".gif":
        from PIL import Image

        pictures = [Image.fromarray(im) for im in images]
        pictures[0].save(path, save_all=True, append_images=pictures[1:], loop=0,
                         duration=int(1000 / FPS), optimize=False)
        return
    import imageio_ffmpeg

    first = next(images)
    h, w = first.shape[:2]
    writer = imageio_ffmpeg.write_frames(str(path), (w, h), fps=FPS, codec="libx264",
                                         pix_fmt_out="yuv420p", macro_block_size=2,
                                         output_params=["-f", "mp4"], ffmpeg_log_level="error")
    writer.send(None)
    writer.send(first)
    for im in images:
        writer.send(im)
    writer.close()
