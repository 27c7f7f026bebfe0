"""Hashes for manifests: stable dictionaries and hashes of frozen configs, and content hashes of files."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any


def config_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (frozen) dataclass config; tuples become lists, paths strings."""
    raw = (
        dataclasses.asdict(config)
        if dataclasses.is_dataclass(config) and not isinstance(config, type)
        else dict(config)
    )
    return json.loads(json.dumps(raw, default=str, sort_keys=True))


def stable_hash(payload: Any) -> str:
    """SHA-256 (hex, first 16 characters) of a JSON-serialisable payload with sorted keys."""
    text = json.dumps(payload, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes (names a checkpoint in manifests)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
