"""Reading manifests and the shards of a finished stage."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.hashing import stable_hash
from dtnt_pipeline.io.naming import (
    MANIFEST_FILE,
    PARTIAL_MANIFEST_GLOB,
    PARTIAL_MANIFEST_PATTERN,
    PARTIAL_MANIFEST_RE,
    check_layout,
)

__all__ = ["MANIFEST_FILE", "PARTIAL_MANIFEST_PATTERN", "read_manifest", "read_partial_manifests", "require_stage"]


def read_manifest(stage_dir: Path, command: str | None = None) -> dict[str, Any] | None:
    """The manifest of a stage directory, or None when there is none; StageError when it is not a JSON object
    (naming `command`, the one that writes the stage, in the fix)."""
    path = Path(stage_dir) / MANIFEST_FILE
    if not path.exists():
        return None
    return load_manifest(path, command)


def load_manifest(path: Path, command: str | None = None) -> dict[str, Any]:
    """The JSON object in the manifest file `path`; StageError naming the file and the fix when it is unreadable,
    not JSON or not an object (`[1, 2]`)."""
    fix = f"re-run `{command}` with --overwrite" if command else "re-run the stage's command with --overwrite"
    try:
        payload = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or type(exc).__name__
        raise StageError(f"{path} cannot be read ({reason}): {fix}") from exc
    except ValueError as exc:
        raise StageError(f"{path} is not valid JSON ({str(exc).splitlines()[0]}): {fix}") from exc
    if not isinstance(payload, dict):
        raise StageError(f"{path} holds a JSON {type(payload).__name__}, not a manifest object: {fix}")
    return payload


def partial_manifest_path(stage_dir: Path, shard_index: int, num_shards: int) -> Path:
    """The manifest of job `shard_index` of a stage split into `num_shards` independent jobs."""
    return Path(stage_dir) / PARTIAL_MANIFEST_PATTERN.format(index=shard_index, count=num_shards)


def read_partial_manifests(stage_dir: Path) -> dict[tuple[int, int], dict[str, Any]]:
    """(shard_index, num_shards) -> manifest of every job manifest (`_manifest.shard-I-of-N.json`) present."""
    found: dict[tuple[int, int], dict[str, Any]] = {}
    for path in sorted(Path(stage_dir).glob(PARTIAL_MANIFEST_GLOB)):
        match = PARTIAL_MANIFEST_RE.match(path.name)
        if match:
            found[(int(match["index"]), int(match["count"]))] = load_manifest(path)
    return found


def manifest_hash(manifest: dict[str, Any]) -> str:
    """A stable hash of a manifest (used as downstream input fingerprint)."""
    return stable_hash({k: v for k, v in manifest.items() if k != "created_at"})


def require_stage(stage_dir: Path, stage: str, schema_version: int, command: str | None = None) -> dict[str, Any]:
    """The manifest of a complete upstream stage, or a StageError saying what is wrong (and which `command`
    writes the stage: the fix the message names)."""
    stage_dir = Path(stage_dir)
    command = command or f"the '{stage}' stage"
    check_layout(stage_dir)
    manifest = read_manifest(stage_dir, command)
    if manifest is None:
        raise StageError(f"{stage_dir} has no {MANIFEST_FILE}: run `{command}` first")
    if manifest.get("stage") != stage:
        raise StageError(f"{stage_dir} holds '{manifest.get('stage')}' output, expected '{stage}'")
    if manifest.get("schema_version") != schema_version:
        raise StageError(
            f"{stage_dir} has {stage} schema version {manifest.get('schema_version')}, this code reads "
            f"version {schema_version}: re-run `{command}` with --overwrite"
        )
    if manifest.get("error"):
        raise StageError(f"{stage_dir} is unusable: {manifest['error']}")
    if not manifest.get("complete"):
        raise StageError(f"{stage_dir} is incomplete (an interrupted run?): re-run `{command}` to finish it")
    return manifest
