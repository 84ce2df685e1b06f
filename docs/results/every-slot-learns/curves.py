"""The 6M-step runs of run6m.sh as Markdown tables: for seed 0, per 0.5M-step bin, the
episode-weighted training score, the live share (active transitions / slot-steps of the bin's
updates) and the training time at the bin's end (minutes, the updates' own phases, without
checkpoints), when seed 0 is there; then, for every seed found (runs named ...-seed<s>), the
score per bin, and a summary per run: score at 5.5-6M, training minutes and wall seconds (from
the run's .done file).

Usage: python3 curves.py ROOT
"""

import json
import os
import re
import sys

AGENTS, HORIZON = 512, 32  # the cpu preset's slots and rollout length
BIN_STEPS = 500_000
LAST_BIN = 11  # the last update ends just past 6M: it belongs to 5.5-6M


def load(run_dir: str) -> tuple[dict, dict, dict]:
    """(score, minutes, live share) by bin index from a run's history.jsonl."""
    with open(f"{run_dir}/history.jsonl") as f:
        rows = [json.loads(line) for line in f if line.strip()]
    sums, minutes, live = {}, {}, {}
    elapsed_s, previous = 0.0, 0.0
    for r in rows:
        elapsed_s += r["env_s"] + r["rollout_forward_s"] + r["rollout_other_s"] + r["update_s"]
        b = min(int((r["global_step"] - 1) // BIN_STEPS), LAST_BIN)
        if r.get("episodes"):
            s, e = sums.get(b, (0.0, 0))
            sums[b] = (s + r["score"] * r["episodes"], e + r["episodes"])
        minutes[b] = elapsed_s / 60.0
        live.setdefault(b, []).append((r["global_step"] - previous) / (AGENTS * HORIZON))
        previous = r["global_step"]
    score = {b: s / e for b, (s, e) in sums.items()}
    return score, minutes, {b: sum(v) / len(v) for b, v in live.items()}


def cell(values: dict, b: int, fmt: str) -> str:
    return format(values[b], fmt) if b in values else ""


def seeds(root: str) -> list[int]:
    """Seeds with both runs present: 0 (unsuffixed names) and every -seed<s>."""
    found = {0} if os.path.isdir(f"{root}/new-l0-ep150") else set()
    for name in os.listdir(root):
        if m := re.fullmatch(r"new-l0-ep150-seed(\d+)", name):
            found.add(int(m.group(1)))
    return sorted(s for s in found if os.path.isdir(f"{root}/base-l0-ep150{suffix(s)}"))


def suffix(seed: int) -> str:
    return "" if seed == 0 else f"-seed{seed}"


def wall_s(root: str, which: str, seed: int) -> str:
    try:
        with open(f"{root}/{which}{suffix(seed)}.done") as f:
            return re.search(r"wall_s=(\d+)", f.read()).group(1)
    except (OSError, AttributeError):
        return "running"


def seed_tables(root: str) -> None:
    found = seeds(root)
    runs = {(name, s): load(f"{root}/{which}-l0-ep150{suffix(s)}")
            for s in found for name, which in (("c9ad12d", "base"), ("main", "new"))}
    header = ["steps (M)"] + [f"{name} seed {s}" for name, s in runs]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    bins = sorted({b for score, _, _ in runs.values() for b in score})
    for b in bins:
        print("| " + " | ".join([f"{b * 0.5:.1f}-{b * 0.5 + 0.5:.1f}"] + [
            cell(score, b, ".3f") for score, _, _ in runs.values()]) + " |")
    print()
    print("| run | seed | score 5.5-6M | training minutes | wall s |")
    print("|---|---|---|---|---|")
    for (name, s), (score, minutes, _) in runs.items():
        which = "base" if name == "c9ad12d" else "new"
        print(f"| {name} | {s} | {cell(score, LAST_BIN, '.3f')} | "
              f"{cell(minutes, max(minutes), '.1f')} | {wall_s(root, which, s)} |")


def main(root: str) -> None:
    if 0 in seeds(root):
        seed_zero(root)
        print()
    seed_tables(root)


def seed_zero(root: str) -> None:
    runs = {"c9ad12d": load(f"{root}/base-l0-ep150"), "main": load(f"{root}/new-l0-ep150")}
    header = ["steps (M)"] + [f"{name} {what}" for name in runs
                              for what in ("score", "live share", "minutes")]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    bins = sorted({b for score, _, _ in runs.values() for b in score})
    for b in bins:
        row = [f"{b * 0.5:.1f}-{b * 0.5 + 0.5:.1f}"]
        for score, minutes, live in runs.values():
            row += [cell(score, b, ".3f"), cell(live, b, ".3f"), cell(minutes, b, ".1f")]
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main(sys.argv[1])
