"""Self-describing columns: unit, frame, component names and a sentence in every stage field's Arrow metadata.

Every field of every stage schema carries these metadata keys (bytes, as Arrow stores them):

- ``unit``: ``m``, ``s``, ``rad``, ``m/s``, ``ms``, ``1`` (dimensionless: probabilities, counts, indices) or
  ``none`` (identifiers, text, enum codes, flags); for vectors of components, one unit per component,
  comma-separated (``m,m,m,m,s,s``);
- ``frame``: ``normalised`` (the sample's frame: origin at the target's last observed position, its heading
  along +y; ``normalised = R(theta_rad) @ (world - origin)``), ``world`` (the dataset's own map/city frame) or
  ``none`` (not a position or a direction);
- ``components``: the names of the innermost fixed-size vector's components, comma-separated (``x,y`` for a
  point; the 6 of ``agent_vectors``, the 5 of ``map_vectors``); absent for scalars and plain lists;
- ``description``: one sentence.

pyarrow shows them as ``schema.field(name).metadata``. Readers that drop Arrow field metadata (polars, DuckDB)
see the same table as JSON in the schema-level key ``dtnt.columns`` of every shard (``{"frames": {...},
"columns": {name: {unit, frame, components?, description}}}``): ``pq.read_schema(f).metadata``,
``pl.read_parquet_metadata(f)``, DuckDB's ``parquet_kv_metadata(f)``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import pyarrow as pa

UNITS = frozenset({"m", "s", "rad", "m/s", "ms", "1", "none"})
FRAMES = {
    "normalised": "the sample's normalised frame: origin at the target's last observed position, target heading "
    "along +y; normalised = R(theta_rad) @ (world - origin), R(t) = [[cos t, -sin t], [sin t, cos t]]",
    "world": "the dataset's own world (map / city) frame, as the raw files give it",
    "none": "not a position or a direction",
}
COLUMNS_KEY = b"dtnt.columns"
META_KEYS = (b"unit", b"frame", b"description")


def column(
    name: str,
    type_: pa.DataType,
    *,
    unit: str,
    frame: str,
    description: str,
    components: Sequence[str] | None = None,
) -> pa.Field:
    """A field with its unit / frame / components / description metadata (ValueError on an unknown word)."""
    units = unit.split(",")
    if any(u not in UNITS for u in units) or frame not in FRAMES:
        raise ValueError(f"{name}: unknown unit {unit!r} or frame {frame!r}")
    if components is not None and len(units) not in (1, len(components)):
        raise ValueError(f"{name}: {len(units)} units for {len(components)} components")
    metadata = {"unit": unit, "frame": frame, "description": description}
    if components is not None:
        metadata["components"] = ",".join(components)
    return pa.field(name, type_, metadata=metadata)


def described_schema(fields: Sequence[pa.Field]) -> pa.Schema:
    """The schema of ``fields`` with the JSON table of their metadata under ``dtnt.columns``."""
    table = {f.name: {key.decode(): value.decode() for key, value in (f.metadata or {}).items()} for f in fields}
    payload = {"frames": FRAMES, "columns": table}
    return pa.schema(list(fields), metadata={COLUMNS_KEY: json.dumps(payload, sort_keys=True).encode()})


def column_docs(schema: pa.Schema) -> dict[str, dict[str, str]]:
    """Column name -> its metadata (unit, frame, components, description) as strings."""
    return {f.name: {k.decode(): v.decode() for k, v in (f.metadata or {}).items()} for f in schema}
