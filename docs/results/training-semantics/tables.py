"""The tables of the training-semantics rerun (run.sh): training curves in 2M-step bins and the
closed-loop evaluations of the final checkpoints, as Markdown on stdout.

Usage: python docs/results/training-semantics/tables.py ROOT

Curve rates are episode-weighted over the updates of a bin (each update logs the rates of the
episodes that ended in it); the KL to the anchor is the mean over a bin's updates (logged only by
the anchored runs). Evaluations are mean ± s.e. clustered by scenario, from `spiced eval --json`.
"""
import json
import math
import sys
from pathlib import Path

RUNS = {"λ=0, 90-step": "l0-ep90-s0", "λ=0.075, 90-step": "l0.075-ep90-s0",
        "λ=0, 150-step": "l0-ep150-s0", "λ=0.075, 150-step": "l0.075-ep150-s0"}
CURVE = {"score": "score", "goal_rate": "goal", "collision_rate": "collision",
         "offroad_rate": "off-road", "kl_to_anchor": "KL"}
EVALS = {"self-play-150": "self-play, 150 steps", "self-play-91": "self-play, 91 steps",
         "human-replay-91": "human-replay", "idm-91": "IDM"}
METRICS = {"score": "score", "goal_reached": "goal", "collision": "collision",
           "offroad": "off-road", "route_progress": "progress", "ade": "ADE (m)",
           "episode_length": "length (steps)", "kl_to_anchor": "KL to anchor"}
BIN_STEPS = 2_000_000


def number(x: float) -> str:
    if not math.isfinite(x):
        return ""
    return f"{x:.1f}" if abs(x) >= 10 else f"{x:.2f}" if abs(x) >= 1 else f"{x:.3f}"


def bin_rates(rows: list[dict]) -> list[float]:
    """One bin's rates: episode-weighted for outcomes, a plain mean for the KL."""
    out = []
    for key in CURVE:
        have = [r for r in rows if isinstance(r.get(key), (int, float)) and math.isfinite(r[key])]
        if key == "kl_to_anchor":
            out.append(sum(r[key] for r in have) / len(have) if have else math.nan)
            continue
        episodes = sum(r.get("episodes", 0) for r in have)
        total = sum(r[key] * r.get("episodes", 0) for r in have)
        out.append(total / episodes if episodes else math.nan)
    return out


def curve_table(run: Path) -> list[str]:
    """Bin k holds the updates that ended in (k, k+1] x 2M steps; the last update, which may
    pass the requested steps by part of an env step, stays in the last bin."""
    rows = [json.loads(line) for line in (run / "history.jsonl").open() if line.strip()]
    rows = [r for r in rows if "score" in r]
    if not rows:
        return ["No episode has ended yet."]
    requested = json.loads((run / "spec.json").read_text())["spec"]["total_steps"]
    bins: dict[int, list[dict]] = {}
    for row in rows:
        k = min(int(row["global_step"] - 1) // BIN_STEPS, math.ceil(requested / BIN_STEPS) - 1)
        bins.setdefault(k, []).append(row)
    lines = [f"{rows[-1]['global_step'] / 1e6:.2f}M of {requested / 1e6:.0f}M steps.", "",
             "| steps (M) | " + " | ".join(CURVE.values()) + " |",
             "|---" * (len(CURVE) + 1) + "|"]
    for k, members in sorted(bins.items()):
        lo = k * BIN_STEPS // 10**6
        lines.append(f"| {lo}-{lo + BIN_STEPS // 10**6} | "
                     + " | ".join(number(x) for x in bin_rates(members)) + " |")
    return lines


def eval_table(root: Path) -> list[str]:
    lines = ["| policy | evaluation | " + " | ".join(METRICS.values()) + " |",
             "|---" * (len(METRICS) + 2) + "|"]
    for name, run in RUNS.items():
        for stem, label in EVALS.items():
            path = root / run / f"eval-{stem}.json"
            if not path.exists():
                continue
            metrics = json.loads(path.read_text())["metrics"]
            cells = [f"{number(metrics[k]['mean'])} ± {number(metrics[k]['se'])}"
                     if k in metrics else "" for k in METRICS]
            lines.append(f"| {name} | {label} | " + " | ".join(cells) + " |")
    return lines


def main(root: Path) -> None:
    for name, run in RUNS.items():
        print(f"### Training curve: {name}\n")
        started = (root / run / "history.jsonl").exists()
        print("\n".join(curve_table(root / run)) if started else "Not started.")
        print()
    print("### Closed-loop evaluation of the final checkpoints (100 training scenes × 2 "
          "rollouts)\n")
    print("\n".join(eval_table(root)))


if __name__ == "__main__":
    if len(sys.argv) != 2 or not Path(sys.argv[1]).is_dir():
        sys.exit("error: give one directory, the ROOT that run.sh wrote (usage: tables.py ROOT)")
    try:
        main(Path(sys.argv[1]))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        sys.exit(f"error: {sys.argv[1]}: unreadable run output ({type(exc).__name__}: {exc})")
