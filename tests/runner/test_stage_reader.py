"""`open_stage` reads only what a manifest vouches for: every refusal branch, the stray note, the readers'
error wrapping; the resume check (runner/shard_check.py) of each way a committed shard can be foreign."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io.integrity import RUN_STAMP_KEYS, file_content_hash
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.stage import StageRun, run_stage
from dtnt_pipeline.runner.stage_reader import open_stage, read_shard, read_table
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.workdir import HEATMAPS, WorkDir
from tests.support import _process, rewrite_shard, synthetic_work

COLUMNS = [H.SAMPLE_ID, H.GOALS, H.PROBS]


@pytest.fixture(scope="module")
def stage(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A heatmaps stage of 40 synthetic heatmaps in 3 shards (16, 16, 8 rows)."""
    return WorkDir(synthetic_work(tmp_path_factory.mktemp("reader") / "w", 40)).heatmaps


@pytest.fixture
def copy(tmp_path: Path) -> Path:
    """A stage like `stage`, of its own (its units are files of its own work directory): to break."""
    return WorkDir(synthetic_work(tmp_path / "w", 40)).heatmaps


def _open(path: Path, **kwargs: object) -> object:
    return HEATMAPS.open(path, COLUMNS, **kwargs)  # type: ignore[arg-type]


def test_a_valid_stage_opens_with_every_shard(stage: Path) -> None:
    view = HEATMAPS.open(stage, COLUMNS)
    assert [s.name for s in view.shards] == ["part-00000.parquet", "part-00001.parquet", "part-00002.parquet"]
    assert [s.rows for s in view.shards] == [16, 16, 8] and view.num_rows == 40 and view.strays == ()
    assert set(COLUMNS) <= set(view.columns)
    table = view.read_table([H.SAMPLE_ID])
    files = sorted(stage.glob("part-*"))
    direct = [sid for p in files for sid in pq.read_table(p, columns=[H.SAMPLE_ID]).column(0).to_pylist()]
    assert table.column(0).to_pylist() == direct
    batches = list(view.iter_batches([H.SAMPLE_ID], batch_size=5))
    assert sum(b.num_rows for b in batches) == 40 and max(b.num_rows for b in batches) == 5
    assert view.by_name()["part-00001.parquet"].read([H.SAMPLE_ID]).num_rows == 16
    assert read_table(stage, [H.SAMPLE_ID]).num_rows == 40


def test_a_stray_shard_is_ignored_and_noted(copy: Path, caplog: pytest.LogCaptureFixture) -> None:
    shutil.copy(copy / "part-00000.parquet", copy / "part-00003.parquet")
    with caplog.at_level(logging.WARNING, logger="dtnt.stage"):
        view = _open(copy)
    assert view.num_rows == 40 and [p.name for p in view.strays] == ["part-00003.parquet"]  # type: ignore[attr-defined]
    assert "part-00003.parquet" in caplog.text and "does not list" in caplog.text


@pytest.mark.parametrize(
    "text,needle",
    [("{bad", "is not valid JSON"), ("[1, 2]", "holds a JSON list"), ('"x"', "holds a JSON str")],
)
def test_a_manifest_that_is_not_an_object_is_one_line(copy: Path, text: str, needle: str) -> None:
    (copy / "_manifest.json").write_text(text)
    with pytest.raises(StageError, match=needle) as caught:
        _open(copy)
    assert "_manifest.json" in str(caught.value) and "--overwrite" in str(caught.value)
    assert "\n" not in str(caught.value)


def _edit_manifest(stage_dir: Path, edit: object) -> None:
    path = stage_dir / "_manifest.json"
    manifest = json.loads(path.read_text())
    edit(manifest)  # type: ignore[operator]
    path.write_text(json.dumps(manifest))


@pytest.mark.parametrize(
    "edit,needle",
    [
        (lambda m: m.pop("shards"), "lists no shards"),
        (lambda m: m["shards"][1].pop("content_hash"), "without its size, schema and content hash"),
        (lambda m: m["shards"][0].update(name="../vectors/part-00000.parquet"), "without its size"),
        (lambda m: m["shards"][2].update(rows=9), "other columns or rows"),
        (lambda m: m["shards"][2].update(schema_fingerprint="0"), "other columns or rows"),
        (lambda m: m["shards"][0].update(content_hash="sha256:00"), "has changed since it was written"),
        (lambda m: m.update(complete=False), "incomplete"),
        (lambda m: m.update(stage="goals"), "holds 'goals' output"),
    ],
)
def test_each_manifest_mismatch_is_refused(copy: Path, edit: object, needle: str) -> None:
    _edit_manifest(copy, edit)
    with pytest.raises(StageError, match=needle):
        _open(copy)


@pytest.mark.parametrize("size", [0, 4, 5000, -8])
def test_a_truncated_shard_is_refused_by_its_size(copy: Path, size: int) -> None:
    path = copy / "part-00001.parquet"
    data = path.read_bytes()
    path.write_bytes(data[: size if size >= 0 else len(data) + size])
    with pytest.raises(StageError, match=r"part-00001\.parquet is \d+ bytes, its manifest says"):
        _open(copy)


def test_same_size_damage_is_caught_by_the_footer_or_the_hash(copy: Path) -> None:
    path = copy / "part-00001.parquet"
    data = bytearray(path.read_bytes())
    data[-6] ^= 0xFF  # the footer length: Parquet cannot read the file
    path.write_bytes(bytes(data))
    with pytest.raises(StageError, match=r"part-00001\.parquet is damaged"):
        _open(copy)
    data[-6] ^= 0xFF
    data[len(data) // 3] ^= 0x01  # one bit in the data pages: only the content hash sees it
    path.write_bytes(bytes(data))
    with pytest.raises(StageError, match="has changed since it was written"):
        _open(copy)
    view = _open(copy, verify_hash=False)  # the cheap checks pass; reading it then fails in one line (or not)
    try:
        view.read_table()  # type: ignore[attr-defined]
    except StageError as exc:
        assert "part-00001.parquet cannot be read" in str(exc)


def test_a_missing_listed_shard_and_a_missing_column(copy: Path) -> None:
    with pytest.raises(StageError, match=r"lacks column\(s\) not_a_column"):
        HEATMAPS.open(copy, [*COLUMNS, "not_a_column"])
    (copy / "part-00002.parquet").unlink()
    with pytest.raises(StageError, match=r"part-00002\.parquet is listed in its manifest but missing"):
        _open(copy)


def test_a_vouched_for_shard_without_a_column_is_refused_by_its_consumer(copy: Path) -> None:
    path = copy / "part-00000.parquet"
    rewrite_shard(path, pq.read_table(path).drop_columns([H.PROBS]))  # its record and manifest follow
    with pytest.raises(StageError, match=rf"part-00000\.parquet lacks column\(s\) {H.PROBS}"):
        _open(copy)
    with pytest.raises(StageError, match=rf"lacks column\(s\) {H.PROBS}"):
        read_shard(path, COLUMNS, command="dtnt pseudo-label")


def test_no_rows_is_refused_unless_allowed(tmp_path: Path) -> None:
    out = HEATMAPS.dir(tmp_path)
    source = tmp_path / "empty.parquet"
    pq.write_table(H.ARROW_SCHEMA.empty_table(), source)
    run = StageRun(H.STAGE, H.SCHEMA_VERSION, out, [str(source)], _process, {"t": 1}, H.ARROW_SCHEMA, shard_size=1)
    run_stage(run, RunOptions(progress=False))
    with pytest.raises(StageError, match="holds no rows"):
        _open(out)
    assert open_stage(out, H.STAGE, H.SCHEMA_VERSION, "x", allow_empty=True).num_rows == 0
    assert read_table(out).num_rows == 0  # one empty shard: an empty table
    _edit_manifest(out, lambda m: m.update(shards=[]))
    with pytest.raises(StageError, match="has no shards"):
        open_stage(out, H.STAGE, H.SCHEMA_VERSION, "x", allow_empty=True).read_table()


def test_read_table_needs_a_manifest(tmp_path: Path) -> None:
    with pytest.raises(StageError, match=r"has no _manifest\.json"):
        read_table(tmp_path)


def test_read_shard_turns_arrow_errors_into_one_line(tmp_path: Path) -> None:
    path = tmp_path / "part-00000.parquet"
    path.write_bytes(b"PAR1 not a parquet file")
    with pytest.raises(StageError, match=r"part-00000\.parquet cannot be read .*re-run `dtnt preprocess`"):
        read_shard(path, command="dtnt preprocess")
    with pytest.raises(StageError, match="re-run the command that writes this stage"):
        read_shard(tmp_path / "missing.parquet")


# ---------------------------------------------------------------- the resume check


def _resume(stage_dir: Path) -> None:
    """Re-run the heatmap stage of `synthetic_work` on `stage_dir`'s work directory (the same units)."""
    synthetic_work(stage_dir.parent, 40)


def test_a_resume_reuses_its_own_shards_after_checking_their_hash(copy: Path) -> None:
    before = {p.name: file_content_hash(p) for p in copy.glob("part-*.parquet")}
    _resume(copy)
    assert {p.name: file_content_hash(p) for p in copy.glob("part-*.parquet")} == before


@pytest.mark.parametrize(
    "damage,needle",
    [
        ("truncate", "is damaged"),
        ("foreign", "was made from other inputs"),
        ("other_shard", "was made from other input units"),
        ("no_record", "has no readable record"),
        ("bit", "has changed since it was written"),
        ("drop_column", "lacks column"),
        ("old", "written by an older dtnt-pipeline"),
        ("recompressed", r"is \d+ bytes, \d+ when it was written"),
        ("retyped", "has other columns or types than this stage"),
    ],
)
def test_a_resume_refuses_a_shard_it_did_not_write(copy: Path, tmp_path: Path, damage: str, needle: str) -> None:
    path = copy / "part-00001.parquet"
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[:5000])
    elif damage == "foreign":  # the same shard of another work directory (other inputs, same config)
        other = WorkDir(synthetic_work(tmp_path / "other", 41)).heatmaps
        shutil.copy(other / path.name, path)
    elif damage == "other_shard":
        shutil.copy(copy / "part-00000.parquet", path)
        shutil.copy(copy / "_shards" / "part-00000.json", copy / "_shards" / "part-00001.json")
    elif damage == "no_record":
        (copy / "_shards" / "part-00001.json").unlink()
    elif damage == "bit":
        data = bytearray(path.read_bytes())
        data[len(data) // 3] ^= 0x01
        path.write_bytes(bytes(data))
    elif damage == "drop_column":
        pq.write_table(pq.read_table(path).drop_columns([H.PROBS]), path)
    elif damage == "recompressed":  # the same rows and stamp, other bytes
        stamp = {k: v for k, v in (pq.ParquetFile(path).metadata.metadata or {}).items() if k in RUN_STAMP_KEYS}
        pq.write_table(pq.read_table(path).replace_schema_metadata(stamp), path, compression="gzip")
    elif damage == "retyped":
        table = pq.read_table(path)
        column = table.schema.get_field_index(H.NUM_CANDIDATES)
        pq.write_table(table.set_column(column, H.NUM_CANDIDATES, table.column(column).cast("int64")), path)
    else:  # no run stamp in its metadata (what a writer before the stamp wrote)
        table = pq.read_table(path)
        kept = {k: v for k, v in (table.schema.metadata or {}).items() if k not in RUN_STAMP_KEYS}
        pq.write_table(table.replace_schema_metadata(kept), path)
    manifest = (copy / "_manifest.json").read_text()
    with pytest.raises(StageError, match=needle) as caught:
        _resume(copy)
    assert str(path) in str(caught.value) and "--overwrite" in str(caught.value)
    assert (copy / "_manifest.json").read_text() == manifest  # the refusal changed nothing


def test_a_split_run_keeps_each_shards_record_through_the_merge(tmp_path: Path) -> None:
    """Two jobs (`--num-shards 2`) write their own shards and records; the merged manifest lists every shard with
    the hash of its bytes, and `open_stage` reads it."""
    source = WorkDir(synthetic_work(tmp_path / "ref", 40)).heatmaps
    units = sorted(str(p) for p in (tmp_path / "ref" / "heatmap-rows").glob("*.parquet"))
    out = HEATMAPS.dir(tmp_path / "split")
    for job in (0, 1):
        config = {"helper": "tests.setpred_helper", "cell_size_m": 1.0}  # synthetic_work's (its shards' run stamp)
        run = StageRun(H.STAGE, H.SCHEMA_VERSION, out, units, _process, config, H.ARROW_SCHEMA, shard_size=1,
                       input_fingerprint="test-40", shard_index=job, num_shards=2)  # fmt: skip
        run_stage(run, RunOptions(progress=False))
    manifest = json.loads((out / "_manifest.json").read_text())
    assert [e["name"] for e in manifest["shards"]] == [f"part-0000{i}.parquet" for i in range(3)]
    for entry in manifest["shards"]:
        path = out / entry["name"]
        assert entry["content_hash"] == file_content_hash(path) and entry["bytes"] == path.stat().st_size
        assert entry["content_hash"] == file_content_hash(source / entry["name"])  # the same bytes as one run
    assert HEATMAPS.open(out, COLUMNS).num_rows == 40


def test_the_manifest_summary_refuses_a_shard_its_record_does_not_describe(copy: Path) -> None:
    """What `dtnt merge-manifests` and a finished run do before listing a shard: its record must describe it."""
    from dtnt_pipeline.runner.shards import summarise_shards

    shards = [(0, 1), (1, 1), (2, 1)]
    entries, counts = summarise_shards(copy, shards)
    assert [e["content_hash"] for e in entries] == [file_content_hash(copy / e["name"]) for e in entries]
    assert counts["rows"] == 40 and counts["shards"] == 3
    path = copy / "part-00001.parquet"
    pq.write_table(pq.read_table(path), path, compression="gzip")
    with pytest.raises(StageError, match=r"part-00001\.parquet is \d+ bytes and 16 rows, its record says"):
        summarise_shards(copy, shards)
    path.write_bytes(b"PAR1")
    with pytest.raises(StageError, match=r"part-00001\.parquet is damaged"):
        summarise_shards(copy, shards)
    (copy / "_shards" / "part-00001.json").unlink()
    with pytest.raises(StageError, match="has no record of its content hash"):
        summarise_shards(copy, shards)
