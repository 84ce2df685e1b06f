"""`spiced sweep ... --rerun KIND`: run every stage of a kind again, once, and what depends on it.

A rerun is a request recorded in the sweep's storage (`rerun.json`, kind -> the keys it
covers and when it was asked for). Asking for it forgets the covered stages' results (their
`done.json` and outputs, a PPO stage's checkpoint included, so it trains from the start); then
the ordinary machinery runs them, since they are missing. The stages covered are the kind's
stages in the plan and every stage downstream of one (an evaluation of a retrained policy is
not the evaluation of the old one).

"Once": the request stays in `rerun.json` until every stage it covers is done again, and is
dropped then. While it is open, `--rerun` of the same kind continues it (stages already redone
stay done), so a rerun that was interrupted and is asked for again does not start over, ever;
a run without `--rerun` also finishes it (the covered stages are missing) and reruns nothing
else. Only a `--rerun` given after the request was completed reruns the kind again.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence

from experiments.pipeline import directories as dirs
from sweeps.grids import Plan
from sweeps.ledger import Ledger

RERUN_FILE = dirs.RERUN


def covered(plan: Plan, kind: str) -> list[str]:
    """Keys of the plan's stages of `kind` and of every stage downstream of one, in order."""
    hit: set[str] = set()
    for key in plan.order():  # inputs come first, so a dependent sees its inputs' marks
        node = plan.stages[key]
        if node.kind == kind or any(k in hit for k in node.inputs.values()):
            hit.add(key)
    return [k for k in plan.order() if k in hit]


def open_requests(ledger: Ledger) -> dict[str, dict]:
    """The rerun requests of a sweep directory not yet completed, by kind."""
    payload = ledger.read_object(RERUN_FILE) or {}
    requests = payload.get("requests")
    # unreadable: as if none were open (the stages' own records decide)
    return dict(requests) if isinstance(requests, dict) else {}


def planned_reruns(plan: Plan, ledger: Ledger, kinds: Iterable[str]) -> dict[str, list[str]]:
    """What `--rerun kinds` would forget now, by kind: the covered stages that are not
    missing, for the kinds without an open request (an open one is continued). Writes
    nothing (`--plan`)."""
    requests = open_requests(ledger)
    return {kind: [k for k in covered(plan, kind) if ledger.status(k) != "missing"]
            for kind in dict.fromkeys(kinds) if kind not in requests}


def start_reruns(plan: Plan, ledger: Ledger, kinds: Sequence[str]) -> list[str]:
    """Open a request per kind (continuing any open one) and forget what it covers; -> notes
    for the summary. Called before every run, with or without kinds: a request whose
    forgetting was killed half-way is completed first (nothing ran since), so a kill never
    leaves half a kind rerun and the other half silently kept."""
    notes = []
    requests = open_requests(ledger)
    for kind, request in requests.items():
        if request.get("state") == "forgetting":
            _forget_all(ledger, requests, kind, request["keys"])
    for kind in dict.fromkeys(kinds):
        if kind in requests:
            notes.append(f"rerun: continuing the {kind} rerun asked at "
                         f"{requests[kind]['requested_at']} (stages already redone stay done)")
            continue
        keys = covered(plan, kind)
        now = time.time()
        requests[kind] = {"requested_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(now)),
                          "requested_unix_s": now, "keys": keys}
        _forget_all(ledger, requests, kind, keys)
        own = sum(plan.stages[k].kind == kind for k in keys)
        notes.append(f"rerun: {own} {kind} stage(s) and {len(keys) - own} downstream of them")
    return notes


def _forget_all(ledger: Ledger, requests: dict, kind: str, keys: list[str]) -> None:
    """Record the request as forgetting, forget its stages, then record it open."""
    for state in ("forgetting", "open"):
        requests[kind]["state"] = state
        ledger.write_object(RERUN_FILE, {"requests": requests})
        if state == "forgetting":
            for key in keys:
                ledger.forget(key)


def finish_reruns(plan: Plan, ledger: Ledger) -> None:
    """Drop the requests whose covered stages (those still in the plan) are all done."""
    requests = open_requests(ledger)
    still = {kind: r for kind, r in requests.items()
             if any(k in plan.stages and ledger.status(k) != "done" for k in r["keys"])}
    if still == requests:
        return
    if still:
        ledger.write_object(RERUN_FILE, {"requests": still})
    else:
        ledger.delete_object(RERUN_FILE)

