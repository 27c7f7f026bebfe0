"""The names of everything in a stage directory besides the shards: the single owner of the layout.

Arrow and pandas read a directory as one dataset and ignore every file whose name starts with `_` or `.` (the
Hive convention); polars and DuckDB need the glob `DIR/part-*.parquet` (docs/data_formats.md). A stage
directory holds only `part-*.parquet` under ordinary names::

    part-00000.parquet                 # the shards (the dataset)
    _manifest.json                     # config, fingerprints, counts, versions; "complete": true at the end
    _manifest.shard-1-of-3.json        # only with --shard-index 1 --num-shards 3: that job's own manifest
    _errors.jsonl                      # all shards' error records, in shard order
    _errors/part-00000.jsonl           # one shard's error records (written before its parquet)
    _shards/part-00000.json            # one shard's record: rows, bytes, schema, content hash (io/integrity.py)
    _config.yaml                       # the command's resolved options (`dtnt <cmd> --config` replays them)
    .part-00000.parquet.<pid>-<token>.incomplete   # a file being written (atomic rename when complete)

Directories written before this layout (`manifest.json`, `errors.jsonl`, `part-*.errors.jsonl` beside the
shards) are refused with a StageError naming the fix (`--overwrite`), never read or mixed with new files.
"""

from __future__ import annotations

import re
from pathlib import Path

from dtnt_pipeline.errors import StageError

MANIFEST_FILE = "_manifest.json"
PARTIAL_MANIFEST_PATTERN = "_manifest.shard-{index}-of-{count}.json"
PARTIAL_MANIFEST_GLOB = "_manifest.shard-*-of-*.json"
PARTIAL_MANIFEST_RE = re.compile(r"^_manifest\.shard-(?P<index>\d+)-of-(?P<count>\d+)\.json$")
ERRORS_FILE = "_errors.jsonl"
CONFIG_FILE = "_config.yaml"  # the options a run was given, resolved (cli/config_file.py): replay with --config
ERRORS_DIR = "_errors"
SHARDS_DIR = "_shards"
TEMP_PREFIX = "."
INCOMPLETE_SUFFIX = ".incomplete"

# The layout before the `_` prefixes: any of these in a stage directory marks it as old.
LEGACY_NAMES = ("manifest.json", "errors.jsonl")
LEGACY_GLOBS = ("part-*.errors.jsonl", "manifest.shard-*-of-*.json", "part-*.parquet.*.incomplete")


def shard_errors_path(out_dir: Path, shard_name: str) -> Path:
    """The error file of shard `shard_name` (`part-00000.parquet` -> `_errors/part-00000.jsonl`)."""
    return Path(out_dir) / ERRORS_DIR / shard_name.replace(".parquet", ".jsonl")


def shard_record_path(out_dir: Path, shard_name: str) -> Path:
    """The record of shard `shard_name` (`part-00000.parquet` -> `_shards/part-00000.json`), written before the
    shard is renamed into place."""
    return Path(out_dir) / SHARDS_DIR / shard_name.replace(".parquet", ".json")


def temp_name(name: str, token: str) -> str:
    """The hidden name a file is written under before its atomic rename to `name`."""
    return f"{TEMP_PREFIX}{name}.{token}{INCOMPLETE_SUFFIX}"


def legacy_files(stage_dir: Path) -> list[Path]:
    """Files of the old layout (metadata under names Parquet readers try to read) in `stage_dir`, sorted."""
    stage_dir = Path(stage_dir)
    if not stage_dir.is_dir():
        return []
    found = [stage_dir / name for name in LEGACY_NAMES if (stage_dir / name).exists()]
    for pattern in LEGACY_GLOBS:
        found.extend(stage_dir.glob(pattern))
    return sorted(set(found))


def check_layout(stage_dir: Path) -> None:
    """StageError when `stage_dir` was written with the old layout (the fix: re-run with --overwrite)."""
    old = legacy_files(stage_dir)
    if old:
        shown = ", ".join(p.name for p in old[:3]) + (" ..." if len(old) > 3 else "")
        raise StageError(
            f"{stage_dir} was written by an older dtnt-pipeline ({shown}: metadata that Parquet readers cannot "
            "skip; this version names it _manifest.json, _errors.jsonl, _errors/). Re-run the stage that wrote it "
            "with --overwrite (without --shard-index/--num-shards) to rebuild it in the new layout"
        )
