"""The CLI contract of the learning commands (`train bc`, `train rl`, `demos extract`, `eval`,
`eval realism`) under bad input: an output below a regular file, an existing output without
--overwrite, out-of-range numbers, an unreachable tracking server or an unwritable SQLite path,
and an output that is one of the inputs. Each case exits 1 with one `error:` line naming the
flag or path, no traceback, in seconds, and leaves every file as it was."""

from __future__ import annotations

import pytest

from sim.demos.extract import extract_from_store
from spiced_cli.app import run
from spiced_cli.progress import update_line
from tests.cli_helpers import assert_clean_error, spiced, tree_digest
from tests.eval_fixtures import untrained_bc, untrained_ppo
from tests.sim_fixtures import write_traffic_store

DEAD_SERVER = "http://127.0.0.1:9"  # the discard port: nothing listens there on a test machine


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Inputs and existing outputs of every command: a store, a demonstration set, BC and PPO
    checkpoints, a run directory holding a checkpoint, existing eval and realism outputs, and
    a regular file to put outputs below."""
    import shutil


    root = tmp_path_factory.mktemp("contract_train")
    write_traffic_store(root / "store", 3, "ct")
    extract_from_store(root / "store", root / "demos", n_scenarios=2)
    untrained_bc(root / "bc.pt")
    untrained_ppo(root / "ppo.pt")
    (root / "run").mkdir()
    shutil.copy(root / "ppo.pt", root / "run" / "latest.pt")
    for name in ("eval_out", "realism_out"):
        (root / name).mkdir()
        (root / name / "summary.json").write_text("{}")
    (root / "file.txt").write_text("a regular file\n")
    return root


def _cases():
    """(id, argv with {root} placeholders, fragments the error line must hold)."""
    B = "{root}/file.txt"  # outputs below a regular file
    rl = ("train", "rl", "{root}/store", "--agents", "8")
    bc = ("train", "bc", "{root}/demos")
    ev = ("eval", "{root}/ppo.pt", "{root}/store")
    re = ("eval", "realism", "--scenarios", "{root}/store", "--policy", "log")
    dx = ("demos", "extract", "{root}/store")
    not_dir = "not a directory"
    return [
        # an output below a regular file
        ("bc-below-file", (*bc, "--out", f"{B}/a.pt"), ("--out", not_dir)),
        ("rl-below-file", (*rl, "--out", f"{B}/run"), ("--out", not_dir)),
        ("demos-below-file", (*dx, f"{B}/d", "--limit", "2"), ("OUT", not_dir)),
        ("eval-below-file", (*ev, "--out", f"{B}/e"), ("--out", not_dir)),
        ("realism-below-file", (*re, "--out", f"{B}/r"), ("--out", not_dir)),
        ("rl-out-is-file", (*rl, "--out", B), ("--out", not_dir)),
        # an existing output without --overwrite
        ("bc-exists", (*bc, "--out", "{root}/bc.pt"), ("--out", "exists", "--overwrite")),
        ("rl-holds-run", (*rl, "--out", "{root}/run"), ("--out", "holds a run", "--resume")),
        ("demos-exists", (*dx, "{root}/demos", "--limit", "2"), ("OUT", "exists")),
        ("eval-exists", (*ev, "--out", "{root}/eval_out"), ("--out", "exists", "--overwrite")),
        ("realism-exists", (*re, "--out", "{root}/realism_out"), ("--out", "exists")),
        ("rl-resume-and-overwrite", (*rl, "--out", "{root}/run", "--resume", "--overwrite"),
         ("--resume", "--overwrite")),
        # out-of-range numbers, named by their flag
        ("rl-steps", (*rl, "--out", "{root}/new", "--steps", "-5"), ("--steps",)),
        ("rl-threads", (*rl, "--out", "{root}/new", "--threads", "0"), ("--threads",)),
        ("rl-agents", (*rl, "--out", "{root}/new", "--agents", "0"), ("--agents",)),
        ("rl-kl-sample", (*rl, "--out", "{root}/new", "--kl-sample", "0"), ("--kl-sample",)),
        ("rl-limit", (*rl, "--out", "{root}/new", "--limit", "0"), ("--limit",)),
        ("bc-lr", (*bc, "--out", "{root}/new.pt", "--lr", "0"), ("--lr",)),
        ("bc-max-epochs", (*bc, "--out", "{root}/new.pt", "--max-epochs", "0"),
         ("--max-epochs",)),
        ("bc-batch-size", (*bc, "--out", "{root}/new.pt", "--batch-size", "0"),
         ("--batch-size",)),
        ("eval-rollouts", (*ev, "--rollouts", "0"), ("--rollouts",)),
        ("eval-threads", (*ev, "--threads", "0"), ("--threads",)),
        ("realism-rollouts", (*re, "--rollouts", "0"), ("--rollouts",)),
        ("demos-limit", (*dx, "{root}/new", "--limit", "0"), ("--limit",)),
        ("demos-minutes", (*dx, "{root}/new", "--minutes", "0"), ("--minutes",)),
        # tracking that cannot work: fails at once, before anything is read or trained
        ("bc-dead-server", (*bc, "--out", "{root}/new.pt", "--tracking-uri", DEAD_SERVER),
         ("--tracking-uri", DEAD_SERVER)),
        ("rl-dead-server", (*rl, "--out", "{root}/new", "--tracking-uri", DEAD_SERVER),
         ("--tracking-uri", DEAD_SERVER)),
        ("eval-dead-server", (*ev, "--tracking-uri", DEAD_SERVER),
         ("--tracking-uri", DEAD_SERVER)),
        ("realism-dead-server", (*re, "--tracking-uri", DEAD_SERVER),
         ("--tracking-uri", DEAD_SERVER)),
        ("bc-sqlite-below-file", (*bc, "--out", "{root}/new.pt", "--tracking-uri", f"{B}/m.db"),
         ("--tracking-uri", not_dir)),
        ("rl-sqlite-below-file", (*rl, "--out", "{root}/new", "--tracking-uri", f"{B}/m.db"),
         ("--tracking-uri", not_dir)),
        ("eval-sqlite-below-file", (*ev, "--tracking-uri", f"{B}/m.db"),
         ("--tracking-uri", not_dir)),
        ("realism-sqlite-below-file", (*re, "--tracking-uri", f"{B}/m.db"),
         ("--tracking-uri", not_dir)),
        # an output that is one of the inputs, even with --overwrite
        ("bc-out-is-input", (*bc, "--out", "{root}/demos", "--overwrite"), ("is an input",)),
        ("rl-out-is-store", (*rl, "--out", "{root}/store"), ("is an input",)),
        ("rl-out-is-anchor", (*rl, "--out", "{root}/bc.pt", "--anchor", "{root}/bc.pt"),
         ("is an input",)),
        ("demos-out-is-store", (*dx, "{root}/store", "--limit", "2", "--overwrite"),
         ("is an input",)),
        ("eval-out-is-store", (*ev, "--out", "{root}/store", "--overwrite"), ("is an input",)),
        ("eval-out-is-checkpoint", (*ev, "--out", "{root}/ppo.pt", "--overwrite"),
         ("is an input",)),
        ("realism-out-is-scenarios", (*re, "--out", "{root}/store", "--overwrite"),
         ("is an input",)),
    ]


@pytest.mark.parametrize("case", _cases(), ids=lambda case: case[0])
def test_bad_input_fails_at_once_in_one_line_and_changes_nothing(world, case):
    _, argv, fragments = case
    before = tree_digest(world)
    # timeout_s is a hang guard (a refused input never starts training), not a speed check.
    proc = spiced(*(arg.format(root=world) for arg in argv), timeout_s=120)
    assert_clean_error(proc, *fragments)
    assert tree_digest(world) == before
    assert not (world / "new").exists() and not (world / "new.pt").exists()


def test_the_train_rl_line_fits_100_columns_with_elapsed_time_and_eta():
    row = {"global_step": 19_123_456_789, "steps_per_s": 123_456.7, "score_recent": 0.41234,
           "goal_rate_recent": 0.5012, "collision_rate_recent": 0.0812, "kl_to_anchor": 99_999.0,
           "entropy": 12.345, "value_loss": 3.2, "clip_fraction": 0.12}
    line = update_line(row, 20_000_000_000, elapsed_s=99 * 86400 + 5000, eta_s=999 * 86400)
    assert len(line) <= 100, (len(line), line)
    assert line.startswith(" 95.6% 19.1B/20B 123k/s 99d 01:23 ETA 999d 00:00 score 0.412")
    assert "KL 99999" in line and "H 12.3" in line and "vloss" not in line
    early = update_line({"global_step": 256, "steps_per_s": 80.0}, 2_000_000, 12.0, None)
    assert early == "  0.0% 256/2M 80/s 0:00:12 ETA - score - goal - coll - KL - H -"


HELP = {("train", "rl"): (("<cpu|paper>", "<self-play|human-replay>", "<auto|cpu|cuda>",
                          "<continue|stop|remove>", "--limit", "--overwrite"),
                         ("--train-scenarios",)),
        ("train", "bc"): (("<auto|cpu|cuda>", "--overwrite", "--tracking-uri"), ()),
        ("demos", "extract"): (("<sdc|vehicles>", "<train|val|test>", "--limit"),
                               ("--scenarios",)),
        ("eval", "policy"): (("<train|val|test>", "IDM speed control", "--tracking-uri",
                              "--overwrite"), ()),
        ("eval", "realism"): (("--overwrite", "--tracking-uri"), ())}


@pytest.mark.parametrize("command", list(HELP), ids=" ".join)
def test_help_describes_every_flag_and_shows_choices(command, capsys, monkeypatch):
    import re


    monkeypatch.setenv("COLUMNS", "250")  # one row per option: no wrapped columns
    assert run([*command, "--help"]) == 0
    text = capsys.readouterr().out
    shown, hidden = HELP[command]
    for word in shown:
        assert word in text, (command, word)
    for word in hidden:
        assert word not in text, (command, word)
    rows = [row for row in text.splitlines() if re.match(r"^│\s+\*?\s*--", row)]
    assert len(rows) > 3
    for row in rows:
        # name, type, description: a row whose text ends after its type has no description
        cells = re.split(r"\s{2,}", row.strip("│ ").strip())
        assert len(cells) >= 2 and not cells[-1].startswith(("<", "[")), (command, row)
        if not row.lstrip("│ *").startswith("--help"):
            assert "<bool>" not in row, (command, row)
