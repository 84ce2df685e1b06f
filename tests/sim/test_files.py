"""sim.files: the overlap rule for outputs, and failed writes that name their path and leave
nothing a retry must refuse."""

from __future__ import annotations

import errno

import pytest

from sim.files import OverlapError, atomic_path, made_directory, refuse_overlap


@pytest.mark.parametrize("output, relation", [
    ("data", "is an input"), ("data/sub", "is inside input"), ("data/sub/deeper", "is inside"),
    (".", "holds input"),
])
def test_an_output_overlapping_an_input_is_refused_naming_both(tmp_path, monkeypatch, output,
                                                              relation):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "data").mkdir()
    with pytest.raises(OverlapError, match=relation) as caught:
        refuse_overlap(output, [tmp_path.parent / "elsewhere", "data"], "OUT")
    assert f"OUT {output} " in str(caught.value) and "data" in str(caught.value)


def test_neighbours_and_prefixes_are_not_overlaps(tmp_path):
    refuse_overlap(tmp_path / "data2", [tmp_path / "data"], "OUT")
    refuse_overlap(tmp_path / "out", [tmp_path / "data", tmp_path / "in/x.json"], "OUT")


def test_a_link_does_not_hide_an_overlap(tmp_path):
    (tmp_path / "data").mkdir()
    (tmp_path / "alias").symlink_to(tmp_path / "data")
    with pytest.raises(OverlapError, match="is inside input"):
        refuse_overlap(tmp_path / "alias" / "sub", [tmp_path / "data"], "--out")


def _full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_failed_atomic_write_names_its_target_and_leaves_nothing(tmp_path, monkeypatch):
    target = tmp_path / "out.json"
    with pytest.raises(OSError) as caught, atomic_path(target) as tmp:
        tmp.write_text("partial")
        _full()
    assert caught.value.filename == str(target) and caught.value.errno == errno.ENOSPC
    assert list(tmp_path.iterdir()) == []


def test_a_made_directory_goes_again_when_the_write_in_it_fails(tmp_path):
    out = tmp_path / "e"
    with pytest.raises(OSError), made_directory(out):
        (out / "episodes.parquet").write_text("partial")
        _full()
    assert not out.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "mine.txt").write_text("mine")
    with pytest.raises(OSError), made_directory(kept):
        _full()
    assert (kept / "mine.txt").read_text() == "mine"
