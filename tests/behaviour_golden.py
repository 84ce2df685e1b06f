"""Golden behaviour records: what the generator and 40 self-play steps produce, compared with
stored values under stated tolerances, so a deliberate behaviour change shows and another CPU
does not.

Two fixtures, each checked apart:
- generated scenes (3 scenes of seed 11: a straight road, a 4-way and a T junction): the
  generator's output against `golden/generated_scenes.npz`, and, separately, 40 steps of the
  simulator on those *stored* scenes (so a generator change cannot move the simulator check);
  every agent's state, observation rows, flags and metrics are kept (generated scenes carry no
  licence).
- real scenes (2 WOMD + 2 GPUDrive JSON scenes from ../shared/data): the same 40 steps, kept
  only as aggregates over agents (sums and absolute sums per step, event counts), because
  trajectories derived from Waymo data may not enter the repository.

Tolerances (`TOLERANCE`): positions, headings and speeds 1e-6 (m, rad, m/s) plus 5e-7 relative
(about 4 float32 ulps, the precision the scene stores them in); observations 1e-5; delta-v and
episode metrics 1e-6 plus 1e-6 relative; rewards, flags, partners, counts, shapes and ids
exactly. An aggregate over n elements gets n times its element's tolerance.

Re-record after a deliberate behaviour change with `python -m tests.behaviour_golden --record`
(the commit says why); `python -m tests.behaviour_golden` prints the worst deviation per entry.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import sys
from pathlib import Path

import numpy as np

from sim.core.env import SimSettings, VecEnv
from sim.core.metrics import episode_metrics
from sim.data.gpudrive_json import read_json_file
from sim.data.scenario import Scenario
from sim.data.womd import read_womd_file
from sim.generator import generate_scene

GOLDEN = Path(__file__).resolve().parent / "golden"
DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
STEPS = 40
GENERATED_SEED = 11
GENERATED_INDICES = (0, 4, 5)  # straight, four_way, t_junction of seed 11

# kind -> (absolute, relative) tolerance of one element; "exact" compares with ==.
TOLERANCE: dict[str, tuple[float, float]] = {
    "state": (1e-6, 5e-7),
    "obs": (1e-5, 0.0),
    "float": (1e-6, 1e-6),
}


# ----------------------------------------------------------------------------- fixtures

def generated_fixture() -> list[Scenario]:
    # Version 1's family mix: the scenes these indices give were recorded under it.
    return [generate_scene(i, seed=GENERATED_SEED, version=1).scenario
            for i in GENERATED_INDICES]


def real_fixture() -> list[Scenario]:
    files = sorted((DATA / "womd").glob("*.tfrecord"))
    scenarios = list(read_womd_file(files[0]))[:2]
    json_files = sorted((DATA / "gpudrive_json").glob("*.json"))[:2]
    return scenarios + [read_json_file(f) for f in json_files]


def scenes_to_arrays(scenarios: list[Scenario]) -> dict[str, np.ndarray]:
    out = {"count": np.array(len(scenarios))}
    for i, s in enumerate(scenarios):
        for f in dataclasses.fields(s):
            out[f"{i}.{f.name}"] = np.asarray(getattr(s, f.name))
    return out


def scenes_from_arrays(arrays) -> list[Scenario]:
    names = [f.name for f in dataclasses.fields(Scenario)]
    scenes = []
    for i in range(int(arrays["count"])):
        kwargs = {}
        for name in names:
            key = f"{i}.{name}"
            if key in arrays:
                value = arrays[key]
                kwargs[name] = value.item() if value.ndim == 0 else value
        scenes.append(Scenario(**kwargs))
    return scenes


def scene_kinds(name: str, value: np.ndarray) -> str:
    field = name.split(".", 1)[1] if "." in name else name
    if value.dtype.kind != "f":
        return "exact"
    return "state" if field in {"x", "y", "z", "heading", "vx", "vy", "goal", "length",
                                "width", "height", "road_points", "tl_stop_point"} else "float"


# ----------------------------------------------------------------------------- simulation

def _actions(rng: np.random.Generator, k: int) -> np.ndarray:
    # Mostly forward with some steering, so the run holds collisions, off-road and goals.
    a = np.empty((k, 3), np.int64)
    a[:, 0] = rng.integers(20, 51, k)
    a[:, 1] = rng.integers(0, 51, k)
    a[:, 2] = rng.integers(43, 84, k)
    return a


def simulate(scenarios: list[Scenario]) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Per-step arrays of 40 seeded self-play steps: name -> [steps, ...], and name -> kind."""
    env = VecEnv(scenarios, SimSettings(record=True, episode_steps=STEPS))
    steps: dict[str, list[np.ndarray]] = {}
    kinds: dict[str, str] = {}

    def keep(name: str, kind: str, value) -> None:
        steps.setdefault(name, []).append(np.array(value, copy=True))
        kinds[name] = kind

    def keep_state() -> None:
        w = env.world
        for name in ("x", "y", "heading", "speed"):
            keep(name, "state", getattr(w, name))
        keep("present", "exact", w.present)

    keep("obs", "obs", env.reset(seed=3))
    keep_state()
    rng = np.random.default_rng(7)
    for _ in range(STEPS):
        obs, reward, terminated, truncated, _ = env.step(_actions(rng, env.num_policy_agents))
        ev = env.events
        keep("obs", "obs", obs)
        keep_state()
        for name, value in (("reward", reward), ("terminated", terminated),
                            ("truncated", truncated), ("collided", ev.collision),
                            ("offroad", ev.offroad), ("goal_reached", ev.goal_reached),
                            ("at_fault", ev.at_fault_collision), ("partner", ev.partner)):
            keep(name, "exact", value)
        keep("delta_v_mps", "float", ev.delta_v_mps)
        keep("at_fault_delta_v_mps", "float", ev.at_fault_delta_v_mps)
    record = {name: np.stack(values) for name, values in steps.items()}
    for name, (value, valid) in sorted(episode_metrics(env.rollout()).items()):
        record[f"metric.{name}"] = np.where(valid, value, 0.0)
        record[f"metric_valid.{name}"] = np.asarray(valid)
        kinds[f"metric.{name}"], kinds[f"metric_valid.{name}"] = "float", "exact"
    return record, kinds


def full_record(scenarios: list[Scenario]) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Every element of the run; observations at every 8th step for every 4th observer (the
    rest of each step's rows is covered by its column sums)."""
    record, kinds = simulate(scenarios)
    obs = record.pop("obs")
    record["obs"] = obs[::8, ::4]
    record["obs.column_sum"] = obs.sum(1, dtype=np.float64)
    record["obs.n"] = np.array(obs.shape[1])
    kinds["obs.column_sum"], kinds["obs.n"] = "obs_sum", "exact"
    return record, kinds


def aggregate_record(scenarios: list[Scenario]) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Sums and absolute sums over agents (per step, per column for observations) and event
    counts: no per-agent value of the run."""
    record, kinds = simulate(scenarios)
    out, out_kinds = {}, {}
    for name, value in record.items():
        kind = kinds[name]
        per_step = value.ndim >= 2 and not name.startswith("metric")
        axis = 1 if per_step else 0
        if kind == "exact":
            out[f"{name}.count"] = np.count_nonzero(value, axis=axis) if value.dtype == bool \
                else value.astype(np.int64).sum(axis)
            out_kinds[f"{name}.count"] = "exact"
            continue
        v = value.astype(np.float64)
        out[f"{name}.sum"], out[f"{name}.abs_sum"] = v.sum(axis), np.abs(v).sum(axis)
        out_kinds[f"{name}.sum"] = out_kinds[f"{name}.abs_sum"] = f"{kind}_sum"
        out[f"{name}.n"] = np.array(value.shape[axis])
        out_kinds[f"{name}.n"] = "exact"
    return out, out_kinds


# ----------------------------------------------------------------------------- comparison

def deviation(kind: str, actual: np.ndarray, expected: np.ndarray, n: int = 1,
              magnitude: np.ndarray | None = None) -> float:
    """How far `actual` is from `expected` in units of the kind's tolerance (<= 1 passes);
    inf on a shape mismatch or any difference of an exact entry. A sum over n elements whose
    absolute values sum to `magnitude` may differ by n * atol + rtol * magnitude."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    if actual.shape != expected.shape:
        return float("inf")
    if kind == "exact":
        return 0.0 if np.array_equal(actual, expected) else float("inf")
    base = kind.removesuffix("_sum")
    atol, rtol = TOLERANCE[base]
    if expected.size == 0:
        return 0.0
    scale = np.abs(expected.astype(np.float64)) if magnitude is None else magnitude
    allowed = n * atol + rtol * scale
    diff = np.abs(actual.astype(np.float64) - expected.astype(np.float64))
    both_nan = np.isnan(actual) & np.isnan(expected)
    diff = np.where(both_nan, 0.0, diff)
    return float(np.max(np.where(np.isnan(diff), np.inf, diff / allowed)))


def compare(record: dict[str, np.ndarray], kinds: dict[str, str], golden) -> dict[str, float]:
    """Deviation per entry of `record` and `golden` (missing or extra entries: inf)."""
    result = {}
    for name in sorted(set(record) | set(k for k in golden.files if k != "_meta")):
        if name not in record or name not in golden.files:
            result[name] = float("inf")
            continue
        kind = kinds[name]
        n, magnitude = 1, None
        if kind.endswith("_sum"):
            stem = name.rsplit(".", 1)[0]
            n = int(record[f"{stem}.n"])
            if f"{stem}.abs_sum" in golden.files:
                magnitude = golden[f"{stem}.abs_sum"]
        result[name] = deviation(kind, record[name], golden[name], n, magnitude)
    return result


def failures(deviations: dict[str, float]) -> list[str]:
    return [f"{name}: {dev:.3g} x tolerance" for name, dev in deviations.items() if dev > 1.0]


def meta() -> str:
    import numba
    from numpy.lib.introspect import opt_func_info

    cpu = next((line.split(":", 1)[1].strip() for line in _cpuinfo() if "model name" in line),
               platform.processor())
    sin_loop = opt_func_info(func_name="^sin$", signature="float64")["sin"]["dd"]["current"]
    return json.dumps({"numpy": np.__version__, "numba": numba.__version__, "cpu": cpu,
                       "numpy_sin_loop": sin_loop, "python": platform.python_version()})


def _cpuinfo() -> list[str]:
    path = Path("/proc/cpuinfo")
    return path.read_text().splitlines() if path.exists() else []


# ----------------------------------------------------------------------------- records


def generated_scene_record() -> tuple[dict[str, np.ndarray], dict[str, str]]:
    arrays = scenes_to_arrays(generated_fixture())
    return arrays, {k: scene_kinds(k, v) for k, v in arrays.items()}


def stored_generated_scenes() -> list[Scenario]:
    with np.load(GOLDEN / "generated_scenes.npz", allow_pickle=False) as z:
        return scenes_from_arrays({k: z[k] for k in z.files if k != "_meta"})


def generated_sim_record() -> tuple[dict[str, np.ndarray], dict[str, str]]:
    return full_record(stored_generated_scenes())


def real_sim_record() -> tuple[dict[str, np.ndarray], dict[str, str]]:
    return aggregate_record(real_fixture())


RECORDS = {
    "generated_scenes": generated_scene_record,
    "generated_sim": generated_sim_record,
    "real_sim": real_sim_record,
}


def check(name: str) -> list[str]:
    record, kinds = RECORDS[name]()
    with np.load(GOLDEN / f"{name}.npz", allow_pickle=False) as golden:
        return failures(compare(record, kinds, golden))


def write(name: str) -> Path:
    record, _ = RECORDS[name]()
    GOLDEN.mkdir(exist_ok=True)
    path = GOLDEN / f"{name}.npz"
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, _meta=np.array(meta()), **record)
    tmp.replace(path)
    return path


def main(argv: list[str]) -> int:
    names = [n for n in RECORDS if n != "real_sim" or (DATA / "womd").is_dir()]
    if "--record" in argv:
        for name in names:
            print("wrote", write(name))
        return 0
    for name in names:
        record, kinds = RECORDS[name]()
        with np.load(GOLDEN / f"{name}.npz", allow_pickle=False) as golden:
            dev = compare(record, kinds, golden)
            worst = max(dev.items(), key=lambda kv: kv[1])
            print(f"{name}: worst {worst[0]} at {worst[1]:.3g} x tolerance; "
                  f"{len(failures(dev))} failing; recorded on {golden['_meta']}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
