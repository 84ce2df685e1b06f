"""Score by 0.5M-step bins (episode-weighted) and the wall time to reach each bin's end, for the
two 6M-step runs of run.sh; prints a Markdown table. Usage: python curves.py ROOT"""
import json, sys
root = sys.argv[1]
def load(who):
    rows = [json.loads(l) for l in open(f"{root}/{who}-l0-ep150/history.jsonl") if l.strip()]
    bins, wall, live, t, prev = {}, {}, {}, 0.0, 0.0
    for r in rows:
        t += r["env_s"] + r["rollout_forward_s"] + r["rollout_other_s"] + r["update_s"]
        b = min(int((r["global_step"] - 1) // 500_000), 11)  # the last update ends at 6M
        if r.get("episodes"):
            s, e = bins.get(b, (0.0, 0))
            bins[b] = (s + r["score"] * r["episodes"], e + r["episodes"])
        wall[b] = t
        live.setdefault(b, []).append((r["global_step"] - prev) / (512 * 32))
        prev = r["global_step"]
    return ({b: s / e for b, (s, e) in bins.items()}, wall,
            {b: sum(v) / len(v) for b, v in live.items()})
base, base_t, base_l = load("base"); new, new_t, new_l = load("new")
print("| steps (M) | c9ad12d score | c9ad12d live share | c9ad12d minutes | main score | main live share | main minutes |")
print("|---|---|---|---|---|---|---|")
for b in sorted(set(base) | set(new)):
    f = lambda d, k: f"{d[k]:.3f}" if k in d else ""
    m = lambda d, k: f"{d[k] / 60:.1f}" if k in d else ""
    print(f"| {b*0.5:.1f}-{b*0.5+0.5:.1f} | {f(base, b)} | {f(base_l, b)} | {m(base_t, b)} "
          f"| {f(new, b)} | {f(new_l, b)} | {m(new_t, b)} |")
