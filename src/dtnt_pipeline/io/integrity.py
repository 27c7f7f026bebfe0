"""What ties a shard to the run that wrote it: its content hash, byte size, row count and schema fingerprint.

The writer (io/shard_writer.py) feeds every chunk Parquet writes through `HashingSink`, so the SHA-256 of the
file's bytes is known when the file closes, without reading it back. The result, a `ShardRecord`, is written to
`_shards/part-NNNNN.json` before the shard is renamed into place (like its `_errors/part-NNNNN.jsonl`), so it
survives a job split (`_manifest.shard-I-of-N.json`, runner/merge.py) and a resume; the complete `_manifest.json`
lists every shard's record. Each shard's Parquet key-value metadata also carries the run's config hash, input
fingerprint and a hash of its own input units (`stamp`), so a resumed run recognises a shard from another run.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import pyarrow as pa

from dtnt_pipeline.hashing import stable_hash

HASH_NAME = "sha256"  # measured beside blake2b and crc32: see docs/benchmarks.md ("Integrity checks")
HASH_PREFIX = f"{HASH_NAME}:"
CONFIG_HASH_KEY = b"dtnt.config_hash"
INPUT_FINGERPRINT_KEY = b"dtnt.input_fingerprint"
UNITS_HASH_KEY = b"dtnt.units_hash"
RUN_STAMP_KEYS = (CONFIG_HASH_KEY, INPUT_FINGERPRINT_KEY, UNITS_HASH_KEY)
RECORD_KEYS = ("name", "rows", "bytes", "schema_fingerprint", "content_hash")
_LIST_FIELD = re.compile(r"\b(item|element): ")  # Arrow names a list's child "item", Parquet "element"


class HashingSink:
    """A binary file wrapper that hashes and counts every byte written through it (a Parquet writer's sink)."""

    def __init__(self, handle: IO[bytes]) -> None:
        self._handle = handle
        self._digest = hashlib.new(HASH_NAME)
        self.bytes = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        """Write `data` to the file and feed it to the hash."""
        self._digest.update(data)
        self.bytes += len(data)
        return self._handle.write(data)

    def tell(self) -> int:
        """Bytes written so far."""
        return self.bytes

    def flush(self) -> None:
        """Flush the underlying file."""
        self._handle.flush()

    def close(self) -> None:
        """Close the underlying file."""
        self._handle.close()

    @property
    def closed(self) -> bool:
        """Whether the underlying file is closed."""
        return self._handle.closed

    def content_hash(self) -> str:
        """'sha256:<hex>' of everything written so far."""
        return HASH_PREFIX + self._digest.hexdigest()


def file_content_hash(path: Path) -> str:
    """'sha256:<hex>' of a file's bytes (read in 1 MiB blocks)."""
    digest = hashlib.new(HASH_NAME)
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return HASH_PREFIX + digest.hexdigest()


def schema_fingerprint(schema: pa.Schema) -> str:
    """A hash of a schema's column names, types and nullability (its key-value metadata and the names of list
    children, which a Parquet round trip renames, left out)."""
    return stable_hash([[f.name, _LIST_FIELD.sub("", str(f.type)), f.nullable] for f in schema])


def units_hash(units: tuple[str, ...] | list[str]) -> str:
    """A hash of one shard's input units (file paths, upstream shard names)."""
    return stable_hash(list(units))


def stamp(config_hash: str, input_fingerprint: str, units: tuple[str, ...] | list[str]) -> dict[bytes, bytes]:
    """The key-value metadata that ties a shard to its run: config hash, input fingerprint, its units' hash."""
    return {
        CONFIG_HASH_KEY: config_hash.encode(),
        INPUT_FINGERPRINT_KEY: input_fingerprint.encode(),
        UNITS_HASH_KEY: units_hash(units).encode(),
    }


@dataclass(frozen=True)
class ShardRecord:
    """One shard as its writer saw it: file name, rows, bytes, schema fingerprint and 'sha256:<hex>'."""

    name: str
    rows: int
    bytes: int
    schema_fingerprint: str
    content_hash: str

    def to_json(self) -> dict[str, Any]:
        """The record as a JSON object (also the shard's entry in the manifest, with "inputs" added)."""
        return {key: getattr(self, key) for key in RECORD_KEYS}

    @classmethod
    def from_json(cls, payload: Any) -> ShardRecord | None:
        """A record from a JSON object, or None when a key is missing or has the wrong type."""
        if not isinstance(payload, dict):
            return None
        types = {"name": str, "rows": int, "bytes": int, "schema_fingerprint": str, "content_hash": str}
        if any(not isinstance(payload.get(k), t) or isinstance(payload.get(k), bool) for k, t in types.items()):
            return None
        return cls(**{k: payload[k] for k in RECORD_KEYS})


def read_record(path: Path) -> ShardRecord | None:
    """The record stored at `path` (`_shards/part-NNNNN.json`), or None when it is missing or unreadable."""
    try:
        return ShardRecord.from_json(json.loads(Path(path).read_text()))
    except (OSError, ValueError):
        return None
