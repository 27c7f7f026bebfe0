"""Error types shared by every stage.

`InputError` marks a problem with one input (a scenario, a file, a record): the stage records it in
`_errors.jsonl` and goes on with the other inputs. Anything else is a bug or an environment problem.
"""

from __future__ import annotations


class InputError(Exception):
    """One input cannot be used; `kind` is a stable machine-readable tag, the message is for a person.

    Kinds in use: empty_file, missing_column, bad_value, non_finite, no_target, too_few_observed,
    duplicate_timestamp, unknown_city, missing_map, bad_lane, truncated_record, crc_mismatch,
    undecodable, no_lanes, no_goals, bad_sample.
    """

    def __init__(self, kind: str, message: str, *, scenario_id: str | None = None) -> None:
        super().__init__(message)
        self.kind = kind
        self.message = message
        self.scenario_id = scenario_id


class StageError(Exception):
    """A whole stage cannot run (bad configuration, mismatched upstream output, unwritable directory)."""
