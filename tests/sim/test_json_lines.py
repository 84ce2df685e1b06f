"""sim.files.JsonLines: the one policy for a JSON-lines file a kill may have cut (training
histories: the BC stage's and the PPO run's, read by the trainer's resume, the sweep driver's
tracking and the reports)."""

from __future__ import annotations

import json

import pytest

from sim.files import JsonLines, JsonLinesError


def test_rows_round_trip_and_a_missing_file_reads_empty(tmp_path):
    path = tmp_path / "history.jsonl"
    assert JsonLines.read(path) == []
    lines = JsonLines(path, fresh=True)
    lines.append({"update": 1, "score": 0.5})
    lines.append({"update": 2, "score": float("nan")})
    rows = JsonLines.read(path)
    assert [r["update"] for r in rows] == [1, 2] and rows[0]["score"] == 0.5
    assert path.read_text().count("\n") == 2


def test_a_last_line_cut_by_a_kill_is_left_out_and_dropped_before_the_next_append(tmp_path):
    path = tmp_path / "history.jsonl"
    whole = json.dumps({"update": 1}) + "\n"
    path.write_text(whole + '{"update": 2, "sco')  # killed inside the second append
    assert JsonLines.read(path) == [{"update": 1}]
    JsonLines(path).append({"update": 2})
    assert path.read_text() == whole + json.dumps({"update": 2}) + "\n"
    assert [r["update"] for r in JsonLines.read(path)] == [1, 2]


def test_a_whole_last_line_without_its_newline_still_counts_and_blank_lines_are_skipped(
        tmp_path):
    path = tmp_path / "history.jsonl"
    path.write_text('{"update": 1}\n\n  \n{"update": 2}')
    assert [r["update"] for r in JsonLines.read(path)] == [1, 2]


@pytest.mark.parametrize("damaged", ['{"update": 2', "[1, 2]", "null"])
def test_any_other_damaged_line_is_an_error_naming_file_and_line(tmp_path, damaged):
    path = tmp_path / "history.jsonl"
    path.write_text(f'{{"update": 1}}\n{damaged}\n{{"update": 3}}\n')
    with pytest.raises(JsonLinesError, match=f"{path.name}:2: not a JSON object"):
        JsonLines.read(path)
    with pytest.raises(JsonLinesError):
        JsonLines(path)
    assert path.read_text().count("\n") == 3  # left as it was


def test_keep_drops_rows_when_opening_and_fresh_starts_empty(tmp_path):
    path = tmp_path / "history.jsonl"
    path.write_text("".join(json.dumps({"update": u}) + "\n" for u in (1, 2, 3)) + '{"upd')
    JsonLines(path, keep=lambda row: row["update"] <= 2).append({"update": 3})
    assert [r["update"] for r in JsonLines.read(path)] == [1, 2, 3]
    JsonLines(path, fresh=True)
    assert path.read_text() == "" and JsonLines.read(path) == []
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries
