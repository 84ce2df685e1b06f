"""The store's content digest: the same scenarios give the same digest however their files were
written (compression, page checksums, row groups, column order, manifest metadata, the folder
they were imported from); one changed value, another split or another order changes it."""

from __future__ import annotations

import copy
import hashlib
import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from sim.data.importer import import_scenarios
from sim.data.store import ScenarioStore, write_store
from sim.errors import StoreError
from tests.cli_helpers import spiced
from tests.paths import SHARED_DATA
from tests.scenario_factory import random_scenarios

DATA = SHARED_DATA
GPUDRIVE = DATA / "gpudrive_json"


@pytest.fixture(scope="module")
def scenes():
    return random_scenarios(40, seed=5)


@pytest.fixture(scope="module")
def base(tmp_path_factory, scenes):
    path = tmp_path_factory.mktemp("digest") / "base"
    write_store(scenes, path)
    return path


def rewrite(src: Path, dst: Path, columns_reversed: bool = False, **write_options) -> Path:
    """A copy of store `src` whose Parquet files hold the same tables written with other
    pyarrow options; -> dst."""
    shutil.copytree(src, dst)
    for file in sorted(src.glob("*.parquet")):
        table = pq.read_table(file)
        if columns_reversed:
            table = table.select(table.column_names[::-1])
        pq.write_table(table, dst / file.name, **write_options)
    return dst


def manifest_of(store: Path) -> Path:
    """The store's manifest file, whatever its name (`manifest.json` or `_manifest.json`)."""
    return next(p for p in sorted(store.glob("*manifest.json")))


def parquet_bytes(path: Path) -> str:
    digest = hashlib.sha256()
    for file in sorted(path.glob("*.parquet")):
        digest.update(file.read_bytes())
    return digest.hexdigest()


REWRITES = {
    "snappy": {"compression": "snappy"},
    "uncompressed": {"compression": "none"},
    "gzip, no dictionary": {"compression": "gzip", "use_dictionary": False},
    "page checksums off": {"compression": "zstd", "write_page_checksum": False},
    "page checksums on, level 19": {"compression": "zstd", "compression_level": 19,
                                    "write_page_checksum": True},
    "row groups of 5": {"compression": "zstd", "row_group_size": 5},
    "one row group per file": {"compression": "zstd", "row_group_size": 1_000_000},
    "columns in another order": {"compression": "zstd", "columns_reversed": True},
}


@pytest.mark.parametrize("name", sorted(REWRITES))
def test_digest_is_the_same_for_the_same_scenarios_written_otherwise(base, tmp_path, scenes,
                                                                      name):
    copy = rewrite(base, tmp_path / "copy", **REWRITES[name])
    assert parquet_bytes(copy) != parquet_bytes(base)  # other bytes ...
    store = ScenarioStore(copy)
    assert store.content_digest() == ScenarioStore(base).content_digest()  # ... same digest
    # ... and the same scenarios when read, whatever the row groups.
    got = store.read([s.scenario_id for s in scenes])
    assert all(a.equals(b) for a, b in zip(scenes, got, strict=True))


def test_manifest_metadata_and_creation_time_are_not_content(base, tmp_path, scenes):
    again = tmp_path / "again"
    write_store(scenes, again, metadata={"importer": {"sources": ["/somewhere/else"]}})
    manifest = json.loads(manifest_of(again).read_text())
    manifest["created_unix_s"] = 0.0
    manifest_of(again).write_text(json.dumps(manifest))
    assert ScenarioStore(again).content_digest() == ScenarioStore(base).content_digest()


def test_one_changed_value_of_one_agent_changes_the_digest(base, tmp_path, scenes):
    changed = copy.deepcopy(scenes)
    victim = changed[7]
    agent, step = (int(i[0]) for i in victim.valid.nonzero())
    victim.vx[agent, step] += 1e-3  # float32: a representable change
    assert victim.vx[agent, step] != scenes[7].vx[agent, step]
    write_store(changed, tmp_path / "changed")
    assert (ScenarioStore(tmp_path / "changed").content_digest()
            != ScenarioStore(base).content_digest())


def test_split_assignment_and_order_are_content(base, tmp_path, scenes):
    """Another split of the same scenes, or the same splits in another order (what "the first
    N scenarios of a split" reads), is another digest."""
    reference = ScenarioStore(base).content_digest()
    write_store(scenes, tmp_path / "split", fractions=(0.5, 0.25, 0.25))
    write_store(scenes[::-1], tmp_path / "order")
    assert ScenarioStore(tmp_path / "split").content_digest() != reference
    assert ScenarioStore(tmp_path / "order").content_digest() != reference


def test_digest_refuses_files_that_disagree_with_the_manifest(base, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(base, copy)
    manifest = json.loads(manifest_of(copy).read_text())
    ids = manifest["splits"]["train"]["ids"]
    ids[0], ids[1] = ids[1], ids[0]
    manifest_of(copy).write_text(json.dumps(manifest))
    with pytest.raises(StoreError, match="train split's files hold other scenarios"):
        ScenarioStore(copy).content_digest()
    (copy / "train-00000.parquet").write_bytes(b"not parquet")
    with pytest.raises(StoreError, match="train-00000.parquet"):
        ScenarioStore(copy).content_digest()


def test_data_info_json_prints_the_content_digest(base):
    proc = spiced("data", "info", base, "--json")
    assert proc.returncode == 0, proc.stderr
    digest = json.loads(proc.stdout)["content_digest"]
    assert digest == ScenarioStore(base).content_digest() and len(digest) == 64


def test_bench_digest_reports_seconds_and_the_digest(base):
    proc = spiced("bench", "digest", base, "--repeats", 2, "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["content_digest"] == ScenarioStore(base).content_digest()
    assert result["scenarios"] == 40 and len(result["seconds_all"]) == 2
    assert result["seconds_median"] > 0 and result["cpu_seconds_median"] > 0


@pytest.mark.shared_data
@pytest.mark.skipif(not GPUDRIVE.is_dir(), reason="../shared/data is absent")
def test_the_same_files_imported_from_two_folders_have_one_digest(tmp_path):
    files = sorted(GPUDRIVE.glob("*.json"))[:3]
    stores = []
    for folder in ("a", "b/deeper"):
        source = tmp_path / folder
        source.mkdir(parents=True)
        for file in files:
            shutil.copy(file, source / file.name)
        stores.append(tmp_path / f"store-{folder.replace('/', '-')}")
        import_scenarios([source], stores[-1], fmt="gpudrive-json")
    manifests = [json.loads(manifest_of(s).read_text()) for s in stores]
    assert manifests[0]["metadata"] != manifests[1]["metadata"]  # the source paths differ
    first, second = (ScenarioStore(s) for s in stores)
    assert len(first) == len(files) and first.content_digest() == second.content_digest()


def test_a_format_1_store_of_the_same_scenarios_has_the_same_digest(base, tmp_path):
    """Format 2 adds the `split` column and the column descriptions, which are not content: a
    store of format 1 (neither) opens and keeps its digest."""
    old = tmp_path / "old"
    shutil.copytree(base, old)
    for file in sorted(old.glob("*.parquet")):
        table = pq.read_table(file)
        assert "split" in table.column_names and table.schema.metadata
        table = table.drop_columns(["split"]).replace_schema_metadata(None)
        table = table.cast(pa.schema([f.remove_metadata() for f in table.schema]))
        pq.write_table(table, file, compression="zstd")
    manifest = json.loads(manifest_of(old).read_text())
    manifest["format_version"] = 1
    manifest_of(old).write_text(json.dumps(manifest))
    store = ScenarioStore(old)
    assert store.read(store.ids()[:3]) and store.manifest["format_version"] == 1
    assert store.content_digest() == ScenarioStore(base).content_digest()
