"""Small helpers shared by tests (no fixtures here; see conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

from dtnt_pipeline.io.manifest import read_table


def stage_rows(stage_dir: Path) -> pa.Table:
    """All rows of a stage, sorted by sample_id (order-independent comparisons)."""
    table = read_table(stage_dir)
    return table.sort_by("sample_id")


def invoke(args: list[str]) -> tuple[int, str]:
    """Run the `dtnt` CLI in-process; return (exit code, combined output)."""
    from click.testing import CliRunner

    from dtnt_pipeline.cli import main

    result = CliRunner().invoke(main, args, catch_exceptions=False)
    return result.exit_code, result.output


def same_table(a: pa.Table, b: pa.Table) -> bool:
    """Exact equality, NaN included (compares the Arrow IPC serialisation)."""

    def to_bytes(table: pa.Table) -> bytes:
        sink = pa.BufferOutputStream()
        with pa.ipc.new_stream(sink, table.schema) as writer:
            writer.write_table(table.combine_chunks())
        return sink.getvalue().to_pybytes()

    return a.schema == b.schema and to_bytes(a) == to_bytes(b)
