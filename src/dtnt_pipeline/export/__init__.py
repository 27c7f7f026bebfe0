"""`dtnt export`: predictions.parquet + WORK_DIR/vectors/ -> a leaderboard's submission file.

Formats: ``argoverse2`` (`export.argoverse2`), ``waymo`` (`export.waymo`), ``argoverse1`` (`export.argoverse1`,
optional h5py). The checks every format shares are in `export.checks`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from dtnt_pipeline.bounds import check_fields
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.export.checks import FormatSpec, load_submission
from dtnt_pipeline.export.waymo import WaymoHeader
from dtnt_pipeline.workdir import check_output_path

FORMATS = ("argoverse2", "waymo", "argoverse1")


@dataclass(frozen=True)
class ExportConfig:
    """One export: the inputs, the format, the output file and the format's options."""

    vectors_dir: Path
    predictions_path: Path
    format: str
    out: Path
    split: str = "test"
    waymo_header: WaymoHeader = field(default_factory=lambda: WaymoHeader("", ""))
    scenarios_per_shard: int = 10_000

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class ExportResult:
    """What was written: the file, its samples and scenarios, and warnings for a person."""

    out: Path
    num_samples: int
    num_scenarios: int
    warnings: list[str]
    checks: list[str] = field(default_factory=list)  # every check passed, in order (the summary line)


def format_spec(fmt: str) -> FormatSpec:
    """The FormatSpec of a format name."""
    from dtnt_pipeline.export import argoverse1, argoverse2, waymo

    specs = {"argoverse2": argoverse2.SPEC, "waymo": waymo.SPEC, "argoverse1": argoverse1.SPEC}
    if fmt not in specs:
        raise StageError(f"unknown export format {fmt!r}, expected one of {FORMATS}")
    return specs[fmt]


def export(config: ExportConfig) -> ExportResult:
    """Check and write one submission file (StageError with the reason when it would be rejected)."""
    from dtnt_pipeline.export import argoverse1, argoverse2, waymo

    spec = format_spec(config.format)
    check_output_path(config.out)
    header_warnings = []
    if config.format == "waymo":
        waymo.header_message(config.waymo_header)  # refuse a missing account / method before the work
        header_warnings = waymo.header_warnings(config.waymo_header)
    submission = load_submission(config.vectors_dir, config.predictions_path, spec, config.split)
    config.out.parent.mkdir(parents=True, exist_ok=True)
    if config.format == "argoverse2":
        argoverse2.write_argoverse2(submission, config.out)
        written = ["av2 ChallengeSubmission columns"]
    elif config.format == "waymo":
        waymo.write_waymo(submission, config.out, config.waymo_header, config.scenarios_per_shard)
        written = ["account and method name set", "int32 object ids", "16 points at 2 Hz"]
    else:
        argoverse1.write_argoverse1(submission, config.out)
        written = ["integer sequence ids"]
    return ExportResult(
        out=config.out,
        num_samples=len(submission.scenario_ids),
        num_scenarios=len(set(submission.scenario_ids)),
        warnings=submission.warnings + header_warnings,
        checks=submission.checks + written,
    )
