"""Every file name of a training run directory, of a sweep stage's output folder and of a sweep
directory, in one place. Plain names only (no torch, no pyarrow): the trainer, the stages, the
ledger, the results reader and the CLI import it, the CLI before any heavy import.

Run directory (`spiced train rl --out DIR`; a PPO stage's out/run/), experiments.training.rl_run:
    latest.pt       resumable checkpoint, also the final policy
    spec.json       the resolved spec, store and anchor
    history.jsonl   one JSON object per update (sim.files.JsonLines)
    summary.json    final metrics
    tracking.json   the MLflow run's id, so a resume continues the same run

A stage's output folder by kind (experiments.stages.run_stage):
    demos        demos/        a demonstration set (sim.demos.store)
    bc           anchor.pt, history.jsonl (one JSON object per epoch)
    ppo          run/          a run directory, as above
    eval         eval/         episodes.parquet, summary.json (experiments.evaluation.eval_records)
    interactive  store/        a scenario store of the most interactive scenes (sim.data.store)
    realism      realism.json, submission.binproto (experiments.evaluation.realism_rollouts)

Sweep directory (sweeps.ledger):
    sweep.json      the plan
    driver.lock     the running driver
    rerun.json      open --rerun requests (sweeps.rerun)
    stages/KEY/     stage.json, out/ (as above), log.txt, progress.json, failed.json, done.json

With `--storage URI` the same layout lives in storage (sweeps.storage), the record of truth, and
the sweep directory is a working copy; storage holds of a finished stage what RECOMPUTED and
WORKING_COPY_ONLY leave, and a PPO checkpoint without its optimiser (sweeps.ledger).
"""

from __future__ import annotations

# ---------------------------------------------------------------- a run directory
RUN_CHECKPOINT = "latest.pt"
RUN_SPEC = "spec.json"
HISTORY = "history.jsonl"
SUMMARY = "summary.json"
RUN_TRACKING = "tracking.json"
RUN_FILES = (RUN_CHECKPOINT, RUN_SPEC, HISTORY, SUMMARY, RUN_TRACKING)

# ---------------------------------------------------------------- a stage's output folder
ANCHOR = "anchor.pt"
DEMOS_DIR, RUN_DIR, EVAL_DIR, STORE_DIR = "demos", "run", "eval", "store"
EPISODES = "episodes.parquet"
REALISM_RESULTS = "realism.json"
SUBMISSION = "submission.binproto"
# A policy stage's checkpoint, relative to its output folder: a PPO run's, else a BC anchor.
POLICY_CHECKPOINTS = (f"{RUN_DIR}/{RUN_CHECKPOINT}", ANCHOR)
# The training curve of each kind that has one, relative to its output folder.
STAGE_HISTORY = {"bc": HISTORY, "ppo": f"{RUN_DIR}/{HISTORY}"}
# The outputs the reports read, per stage kind: a done stage lacking one is stale.
REPORT_READS = {"eval": (f"{EVAL_DIR}/{EPISODES}",), "bc": (HISTORY,),
                "ppo": (f"{RUN_DIR}/{HISTORY}",), "realism": (REALISM_RESULTS,)}
# What a dependent reads of an input stage, per the input's kind (relative to its output
# folder, a file or a folder): a policy's checkpoint, an anchor's weights, the demonstrations,
# the interactive store. A dependent's done record keeps a digest of these as they were, and an
# input whose digest changed since makes it stale (sweeps.ledger); a rewritten history or
# summary does not.
READ_BY_DEPENDENTS = {"ppo": (f"{RUN_DIR}/{RUN_CHECKPOINT}",), "bc": (ANCHOR,),
                      "demos": (DEMOS_DIR,), "interactive": (STORE_DIR,)}
# What an attempt keeps of an earlier one's outputs: a PPO stage resumes its own run.
KEEP_ON_RETRY = {"ppo": (RUN_DIR,)}
# What a running stage publishes to storage as it goes (sweeps.ledger): a PPO stage its
# resumable state, in this order (the history first, so it never lags the checkpoint).
RESUMABLE = {"ppo": tuple(f"{RUN_DIR}/{name}" for name in (HISTORY, RUN_SPEC, RUN_CHECKPOINT))}
# Outputs that storage holds as a record and a digest only, per kind, by folder or file: they
# are large and recomputed exactly from the store by a consumer that needs them (demonstrations:
# a 180-minute set is about 0.5 GB; the interactive subset is a store of real scenes), or they
# are the rollouts themselves (a realism submission: Waymo-derived trajectories of real scenes).
RECOMPUTED = {"demos": (DEMOS_DIR,), "interactive": (STORE_DIR,)}
WORKING_COPY_ONLY = {"realism": (SUBMISSION,)}
# Files of a recomputed output whose bytes differ between two computations of the same content
# (a store's manifest records when it was written); the digests compared leave them out.
VOLATILE = ("_manifest.json",)

# ---------------------------------------------------------------- a sweep directory
PLAN = "sweep.json"
LOCK = "driver.lock"
RERUN = "rerun.json"
STAGES = "stages"
STAGE_RECORD = "stage.json"
STAGE_OUT = "out"
STAGE_LOG = "log.txt"
PROGRESS = "progress.json"
FAILED = "failed.json"
DONE = "done.json"
ATTEMPT_RECORDS = (DONE, FAILED, PROGRESS)  # what a new attempt of a stage starts without


def stage_artifacts(kind: str) -> tuple[str, ...]:
    """The outputs a stage's tracking run logs, relative to its output folder."""
    if kind in ("demos", "interactive"):
        # The manifests of the sim's formats; imported here, as they pull in pyarrow.
        from sim.data.store import MANIFEST as STORE_MANIFEST
        from sim.demos.store import MANIFEST as DEMOS_MANIFEST

        return ((f"{DEMOS_DIR}/{DEMOS_MANIFEST}",) if kind == "demos"
                else (f"{STORE_DIR}/{STORE_MANIFEST}",))
    return {"bc": (ANCHOR, HISTORY),
            "ppo": tuple(f"{RUN_DIR}/{name}" for name in (RUN_CHECKPOINT, RUN_SPEC, SUMMARY,
                                                          HISTORY)),
            "eval": (f"{EVAL_DIR}/{EPISODES}", f"{EVAL_DIR}/{SUMMARY}"),
            "realism": (REALISM_RESULTS, SUBMISSION)}[kind]
