"""Frozen configuration helpers: stable dictionaries and hashes for manifests."""

from __future__ import annotations

import dataclasses
import hashlib
import json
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
