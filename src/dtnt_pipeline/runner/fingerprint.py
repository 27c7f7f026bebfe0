"""Which data a predictions file was made from: the data fingerprint in its Parquet file metadata.

The fingerprint is the hash of the work directory's `vectors/_manifest.json` (`runner.manifest.manifest_hash`,
the same value checkpoints record as data_hashes["vectors"]). `dtnt predict` writes it; `dtnt evaluate`,
`dtnt plot` and `dtnt export` call `check_fingerprint`, which refuses a file made from other data and warns
once for a file without one (a user's own predictions in the documented columns).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io.naming import MANIFEST_FILE
from dtnt_pipeline.runner.manifest import manifest_hash, read_manifest

FINGERPRINT_KEY = b"dtnt.data_fingerprint"


def data_fingerprint(vectors_dir: Path) -> str:
    """The fingerprint of a vectors stage directory (StageError when it has no manifest)."""
    manifest = read_manifest(Path(vectors_dir))
    if manifest is None:
        raise StageError(f"{vectors_dir} has no {MANIFEST_FILE}: run 'dtnt preprocess' first")
    return manifest_hash(manifest)


def with_fingerprint(schema: pa.Schema, fingerprint: str) -> pa.Schema:
    """`schema` with the data fingerprint in its metadata (what a Parquet writer stores in the footer)."""
    return schema.with_metadata({**(schema.metadata or {}), FINGERPRINT_KEY: fingerprint.encode()})


def open_parquet(path: Path, what: str, fix: str) -> pq.ParquetFile:
    """The Parquet file at `path`; StageError in one line (naming `what` and `fix`) when it is missing, a
    directory or not Parquet."""
    path = Path(path)
    if not path.exists():
        raise StageError(f"{what} {path} not found: {fix}")
    if path.is_dir():
        raise StageError(f"{what} {path} is a directory, not a Parquet file: {fix}")
    try:
        return pq.ParquetFile(path)
    except (pa.ArrowException, OSError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise StageError(f"{what} {path} is not a readable Parquet file ({reason}): {fix}") from exc


def file_fingerprint(path: Path, what: str = "predictions file") -> str | None:
    """The fingerprint stored in a Parquet file's metadata, or None (StageError when it is not Parquet)."""
    fix = "run `dtnt predict` first" if not Path(path).exists() else "give a predictions.parquet from `dtnt predict`"
    metadata = open_parquet(path, what, fix).schema_arrow.metadata or {}
    value = metadata.get(FINGERPRINT_KEY)
    return value.decode() if value is not None else None


def _stderr(message: str) -> None:
    print(message, file=sys.stderr)


def check_fingerprint(predictions: Path, vectors_dir: Path, warn: Callable[[str], None] = _stderr) -> None:
    """Refuse (StageError) predictions made from other data than `vectors_dir`; `warn` one line (once) when
    the file records no fingerprint."""
    stored = file_fingerprint(predictions)
    if stored is None:
        warn(
            f"warning: {predictions} records no data fingerprint (not written by `dtnt predict`); matching it to "
            f"{vectors_dir} by sample id only"
        )
        return
    current = data_fingerprint(vectors_dir)
    if stored != current:
        raise StageError(
            f"{predictions} was made from other data (fingerprint {stored}) than {vectors_dir} ({current}): "
            "predict again on this work directory, or pass the --data it was made from"
        )
