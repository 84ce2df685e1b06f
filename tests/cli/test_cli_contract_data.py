"""The CLI contract for the data, simulator, benchmark, video, report and sweep
commands: bad input is one `error:` line naming the flag or path, exit 1, no traceback, and no
file changed; `data info --check` finds damage; `--json` output parses.

Every bad-input case fails before any heavy work, so each is about a second in a subprocess.
"As read-only" outputs are paths below a regular file (chmod does not stop root).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from sim.data.store import ROW_GROUP_SCENARIOS, ScenarioStore, check_store, write_store
from sim.generator import generate_store
from tests.cli_helpers import assert_clean_error, spiced, tree_digest
from tests.scenario_factory import random_scenarios
from tests.sweep_factory import write_tiny_sweep


@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> tuple[Path, dict]:
    """A tiny generated store, made through the CLI with --json (its output is checked)."""
    out = tmp_path_factory.mktemp("generated") / "tiny"
    proc = spiced("data", "generate", out, "--n", 4, "--seed", 0, "--json")
    assert proc.returncode == 0, proc.stderr
    return out, json.loads(proc.stdout)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """Inputs and existing outputs every bad-input case may touch (digested around each)."""
    root = tmp_path_factory.mktemp("contract")
    write_store(random_scenarios(6, seed=3), root / "store")
    write_store(random_scenarios(3, seed=4, prefix="other"), root / "store2")
    (root / "file.txt").write_text("a regular file: nothing can be written below it\n")
    (root / "a.tfrecord").write_bytes(b"source bytes a")
    (root / "b.tfrecord").write_bytes(b"source bytes b")
    (root / "scenes.bin").write_bytes(b"a source without a data-file name")
    (root / "srcdir").mkdir()
    (root / "srcdir" / "c.json").write_text("{}")
    (root / "old.png").write_bytes(b"an older picture")
    (root / "old.gif").write_bytes(b"an older video")
    write_tiny_sweep(root / "sweep")
    (root / "reports").mkdir()
    (root / "reports" / "tables.md").write_text("older tables\n")
    (root / "reports" / "human_data_scaling.png").write_bytes(b"an older figure")
    return root


BLOCKED = "{w}/file.txt"

# (case id, arguments ({w}: the work folder), fragments the one error line must name)
CASES = [
    # data generate
    ("generate-below-file", ["data", "generate", BLOCKED + "/new"], ["OUT", "file.txt"]),
    ("generate-existing", ["data", "generate", "{w}/store"], ["{w}/store", "--overwrite"]),
    ("generate-n-0", ["data", "generate", "{w}/new", "--n", "0"], ["--n"]),
    ("generate-side", ["data", "generate", "{w}/new", "--traffic-side", "up"],
     ["--traffic-side", "right"]),
    ("generate-family", ["data", "generate", "{w}/new", "--family", "hovercraft_lane"],
     ["--family", "four_way"]),
    # data import
    ("import-below-file", ["data", "import", "{w}/a.tfrecord", BLOCKED + "/new"],
     ["OUT", "file.txt"]),
    ("import-existing", ["data", "import", "{w}/a.tfrecord", "{w}/store"],
     ["{w}/store", "--overwrite"]),
    ("import-forgot-out", ["data", "import", "{w}/a.tfrecord", "{w}/b.tfrecord", "--overwrite"],
     ["OUT {w}/b.tfrecord", "source file"]),
    ("import-forgot-out-file", ["data", "import", "{w}/a.tfrecord", "{w}/scenes.bin",
                                "--overwrite"], ["{w}/scenes.bin", "not a scenario store"]),
    ("import-forgot-out-dir", ["data", "import", "{w}/a.tfrecord", "{w}/srcdir", "--overwrite"],
     ["{w}/srcdir", "not a scenario store"]),
    ("import-out-holds-source", ["data", "import", "{w}/store/_manifest.json", "{w}/store",
                                 "--overwrite"],
     ["OUT {w}/store holds input {w}/store/_manifest.json"]),
    ("import-min-steps-0", ["data", "import", "{w}/a.tfrecord", "{w}/new", "--min-steps", "0"],
     ["--min-steps"]),
    ("import-workers-0", ["data", "import", "{w}/a.tfrecord", "{w}/new", "--workers", "0"],
     ["--workers"]),
    ("import-format", ["data", "import", "{w}/a.tfrecord", "{w}/new", "--format", "csv"],
     ["--format", "womd"]),
    # data render
    ("render-below-file", ["data", "render", "{w}/store", "--index", "0", "--out",
                           BLOCKED + "/p.png"], ["--out", "file.txt"]),
    ("render-existing", ["data", "render", "{w}/store", "--index", "0", "--out", "{w}/old.png"],
     ["--out {w}/old.png", "--overwrite"]),
    ("render-no-scene", ["data", "render", "{w}/store", "--out", "{w}/new.png"],
     ["--scenario", "--index"]),
    ("render-index-neg", ["data", "render", "{w}/store", "--index", "-1", "--out", "{w}/n.png"],
     ["--index"]),
    ("render-index-big", ["data", "render", "{w}/store", "--index", "6", "--out", "{w}/n.png"],
     ["--index 6", "6 scenarios"]),
    ("render-step-neg", ["data", "render", "{w}/store", "--index", "0", "--step", "-1",
                         "--out", "{w}/n.png"], ["--step"]),
    # data filter-interactive
    ("filter-below-file", ["data", "filter-interactive", "{w}/store", BLOCKED + "/f"],
     ["OUT", "file.txt"]),
    ("filter-existing", ["data", "filter-interactive", "{w}/store", "{w}/store2"],
     ["{w}/store2", "--overwrite"]),
    ("filter-into-input", ["data", "filter-interactive", "{w}/store", "{w}/store",
                           "--overwrite"], ["{w}/store", "input"]),
    ("filter-top-0", ["data", "filter-interactive", "{w}/store", "{w}/f", "--top", "0"],
     ["--top"]),
    ("filter-angle", ["data", "filter-interactive", "{w}/store", "{w}/f", "--min-angle-deg",
                      "100"], ["--min-angle-deg"]),
    ("filter-window", ["data", "filter-interactive", "{w}/store", "{w}/f", "--window-s", "-1"],
     ["--window-s"]),
    # data export
    ("export-below-file", ["data", "export", "{w}/store", BLOCKED + "/x"], ["OUT", "file.txt"]),
    ("export-existing", ["data", "export", "{w}/store", "{w}/store2"],
     ["{w}/store2", "--overwrite"]),
    ("export-over-store", ["data", "export", "{w}/store", "{w}/store2", "--overwrite"],
     ["{w}/store2", "not a GPUDrive JSON export"]),
    ("export-format", ["data", "export", "{w}/store", "{w}/x", "--format", "csv"],
     ["--format", "gpudrive-json"]),
    ("export-limit-0", ["data", "export", "{w}/store", "{w}/x", "--limit", "0"], ["--limit"]),
    ("export-no-store", ["data", "export", "{w}/absent", "{w}/x"], ["{w}/absent"]),
    # sim replay and bench sim
    ("replay-limit-0", ["sim", "replay", "{w}/store", "--limit", "0"], ["--limit"]),
    ("replay-old-n-0", ["sim", "replay", "{w}/store", "--n", "0"], ["--n"]),
    ("replay-limit-and-n", ["sim", "replay", "{w}/store", "--limit", "2", "--n", "2"],
     ["--limit", "--n"]),
    ("replay-mode", ["sim", "replay", "{w}/store", "--mode", "idm"], ["--mode", "log"]),
    ("replay-agents", ["sim", "replay", "{w}/store", "--agents", "cars"], ["--agents", "sdc"]),
    ("replay-split", ["sim", "replay", "{w}/store", "--split", "training"], ["--split", "val"]),
    ("bench-sim-limit-0", ["bench", "sim", "{w}/store", "--limit", "0"], ["--limit"]),
    ("bench-sim-repeats-0", ["bench", "sim", "{w}/store", "--repeats", "0"], ["--repeats"]),
    ("bench-sim-agents-0", ["bench", "sim", "{w}/store", "--agents", "0"], ["--agents"]),
    # other benchmarks
    ("bench-generate-n-0", ["bench", "generate", "--n", "0"], ["--n"]),
    ("bench-generate-repeats-0", ["bench", "generate", "--repeats", "0"], ["--repeats"]),
    ("bench-generate-workers-0", ["bench", "generate", "--workers", "0"], ["--workers"]),
    ("generate-workers-0", ["data", "generate", "{w}/new", "--workers", "0"], ["--workers"]),
    ("bench-import-min-steps-0", ["bench", "import", "{w}/a.tfrecord", "--min-steps", "0"],
     ["--min-steps"]),
    ("bench-import-format", ["bench", "import", "{w}/a.tfrecord", "--format", "csv"],
     ["--format"]),
    ("bench-realism-rollouts-0", ["bench", "realism", "--scenarios", "{w}/store", "--rollouts",
                                  "0"], ["--rollouts"]),
    ("bench-realism-repeats-0", ["bench", "realism", "--scenarios", "{w}/store", "--repeats",
                                 "0"], ["--repeats"]),
    ("bench-train-preset", ["bench", "train", "{w}/store", "--preset", "gpu"],
     ["--preset", "paper"]),
    ("bench-train-repeats-0", ["bench", "train", "{w}/store", "--repeats", "0"], ["--repeats"]),
    ("bench-gym-agents-0", ["bench", "gym", "{w}/store", "--agents", "0"], ["--agents"]),
    ("bench-gym-no-store", ["bench", "gym", "{w}/absent"], ["{w}/absent"]),
    # render rollout
    ("video-below-file", ["render", "rollout", "log", "{w}/store", "--index", "0", "--out",
                          BLOCKED + "/v.gif"], ["--out", "file.txt"]),
    ("video-existing", ["render", "rollout", "log", "{w}/store", "--index", "0", "--out",
                        "{w}/old.gif"], ["--out {w}/old.gif", "--overwrite"]),
    ("video-no-scene", ["render", "rollout", "log", "{w}/store", "--out", "{w}/v.gif"],
     ["--scenario", "--index"]),
    ("video-steps-0", ["render", "rollout", "log", "{w}/store", "--index", "0",
                       "--episode-steps", "0", "--out", "{w}/v.gif"], ["--episode-steps"]),
    ("video-mode", ["render", "rollout", "log", "{w}/store", "--index", "0", "--mode", "x",
                    "--out", "{w}/v.gif"], ["--mode", "idm"]),
    # reports
    ("tables-below-file", ["report", "tables", "{w}/sweep", "--out", BLOCKED + "/r"],
     ["--out", "file.txt"]),
    ("tables-existing", ["report", "tables", "{w}/sweep", "--out", "{w}/reports"],
     ["{w}/reports/tables.md", "--overwrite"]),
    ("tables-format", ["report", "tables", "{w}/sweep", "--format", "html"],
     ["--format", "latex"]),
    ("figures-below-file", ["report", "figures", "{w}/sweep", "--out", BLOCKED + "/r"],
     ["--out", "file.txt"]),
    ("figures-existing", ["report", "figures", "{w}/sweep", "--out", "{w}/reports"],
     ["{w}/reports/human_data_scaling.png", "--overwrite"]),
    # sweeps (an existing --out is resumed by design; a file or an unwritable place is not)
    ("sweep-below-file", ["sweep", "kl-coef", "{w}/store", "--out", BLOCKED + "/sw"],
     ["--out", "file.txt"]),
    ("sweep-out-is-file", ["sweep", "kl-coef", "{w}/store", "--out", BLOCKED],
     ["--out", "file.txt", "not a directory"]),
    ("sweep-seeds-0", ["sweep", "kl-coef", "{w}/store", "--seeds", "0"], ["--seeds"]),
    ("sweep-cpus-0", ["sweep", "kl-coef", "{w}/store", "--num-cpus", "0"], ["--num-cpus"]),
    ("sweep-grid", ["sweep", "run", "no-such-grid", "{w}/store"], ["no-such-grid", "kl-coef"]),
]


@pytest.mark.parametrize("args, fragments", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_changes_nothing(work, args, fragments):
    before = tree_digest(work)
    proc = spiced(*(a.format(w=work) for a in args))
    assert_clean_error(proc, *(f.format(w=work) for f in fragments))
    assert tree_digest(work) == before


def test_generate_json_and_plural(generated, tmp_path):
    store, payload = generated
    assert payload["out"] == str(store) and payload["scenarios"] == 4
    assert payload["splits"] == {n: len(ScenarioStore(store).ids(n)) for n in payload["splits"]}
    assert payload["agents"] == ScenarioStore(store).counts["agents"] and payload["seconds"] > 0
    proc = spiced("data", "generate", tmp_path / "one", "--n", 1)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("wrote 1 scenario (") and "scenarios" not in proc.stdout


def test_generate_with_two_workers_writes_the_same_store(generated, tmp_path):
    store, payload = generated
    proc = spiced("data", "generate", tmp_path / "two", "--n", 4, "--seed", 0, "--workers", 2,
                  "--json")
    assert proc.returncode == 0, proc.stderr
    assert payload["workers"] == 1 and json.loads(proc.stdout)["workers"] == 2
    assert ScenarioStore(tmp_path / "two").content_digest() == \
        ScenarioStore(store).content_digest()


def test_bench_generate_json_reports_workers():
    proc = spiced("bench", "generate", "--n", 2, "--repeats", 1, "--workers", 2, "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["workers"] == 2 and result["scenarios_per_repeat"] == 2
    assert result["scenarios_per_s_median"] > 0


def test_render_json(generated, tmp_path):
    store, _ = generated
    out = tmp_path / "one.png"
    proc = spiced("data", "render", store, "--index", 1, "--out", out, "--json")
    assert proc.returncode == 0, proc.stderr
    payload = json.loads(proc.stdout)
    assert payload == {"out": str(out), "scenario_id": ScenarioStore(store).ids()[1],
                       "step": 10}
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = spiced("data", "render", store, "--index", 0, "--out", out, "--overwrite", "--json")
    assert again.returncode == 0 and json.loads(again.stdout)["scenario_id"] != payload[
        "scenario_id"]


def test_info_check_passes_a_healthy_store_and_flags_a_truncated_file(generated, tmp_path):
    store, _ = generated
    proc = spiced("data", "info", store, "--check", "--json")
    assert proc.returncode == 0, proc.stderr
    checked = json.loads(proc.stdout)["check"]
    assert checked["scenarios"] == 4 and checked["files"] == len(list(store.glob("*.parquet")))
    table = spiced("data", "info", store, "--check")
    assert table.returncode == 0 and "healthy" in table.stdout and "{" not in table.stdout

    copy = tmp_path / "damaged"
    shutil.copytree(store, copy)
    victim = sorted(copy.glob("*.parquet"))[0]
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    before = tree_digest(copy)
    # Without --check the content digest still reads every row group: no digest of damage.
    assert_clean_error(spiced("data", "info", copy), victim.name, "damaged")
    assert_clean_error(spiced("data", "info", copy, "--check"), victim.name, "damaged")
    assert tree_digest(copy) == before


def test_check_store_reads_every_row_group(tmp_path):
    write_store(random_scenarios(2 * ROW_GROUP_SCENARIOS + 5, seed=8), tmp_path / "s",
                fractions=(1.0, 0.0, 0.0))
    calls = []
    result = check_store(ScenarioStore(tmp_path / "s"), on_progress=lambda d, t: calls.append(
        (d, t)))
    assert result == {"files": 1, "row_groups": 3, "scenarios": 2 * ROW_GROUP_SCENARIOS + 5}
    assert calls == [(1, 3), (2, 3), (3, 3)]


def test_generate_store_reports_progress_per_scene(tmp_path):
    calls = []
    generate_store(tmp_path / "g", n=3, seed=2, families=["straight"],
                   on_progress=lambda d, t: calls.append((d, t)))
    assert calls == [(1, 3), (2, 3), (3, 3)]


def test_report_json(work, tmp_path):
    proc = spiced("report", "tables", work / "sweep", "--json")
    assert proc.returncode == 0, proc.stderr
    payload = json.loads(proc.stdout)
    assert payload["out"] is None and payload["tables"] > 0 and "| " in payload["text"]
    out = tmp_path / "r"
    proc = spiced("report", "tables", work / "sweep", "--format", "csv", "--out", out, "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["out"] == str(out / "tables.csv")
    assert (out / "tables.csv").is_file()
    proc = spiced("report", "figures", work / "sweep", "--out", out, "--json")
    assert proc.returncode == 0, proc.stderr
    written = json.loads(proc.stdout)["written"]
    assert written and all(Path(p).read_bytes()[:4] == b"\x89PNG" for p in written)


def test_info_check_finds_flipped_bytes_and_a_missing_file(tmp_path):
    """Flipped bytes inside a page (which zstd's raw blocks pass on) fail the page CRC."""
    store = tmp_path / "s"
    write_store(random_scenarios(20, seed=9), store, fractions=(1.0, 0.0, 0.0))
    check_store(ScenarioStore(store))
    victim = store / "train-00000.parquet"
    data = bytearray(victim.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 32] = bytes(b ^ 0xFF for b in data[middle:middle + 32])
    victim.write_bytes(bytes(data))
    assert_clean_error(spiced("data", "info", store, "--check"), victim.name, "damaged")
    victim.unlink()
    assert_clean_error(spiced("data", "info", store, "--check"), victim.name, "missing")


def test_old_n_still_limits_with_a_note(work):
    proc = spiced("sim", "replay", work / "store", "--mode", "log", "--n", 2, "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["scenarios"] == 2
    assert proc.stderr.strip() == "note: --n is now --limit"
