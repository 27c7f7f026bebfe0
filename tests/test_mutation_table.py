"""The mutation check's table stays applicable: every mutant's source text occurs exactly once in its module and
every test it runs exists (`python -m bench.experiments.mutation_check --check`)."""

from __future__ import annotations

from pathlib import Path

from bench.experiments import mutation_check


def test_every_mutant_applies_exactly_once() -> None:
    assert mutation_check.check_mutants() == []


def test_the_check_sees_a_stale_mutant(tmp_path: Path) -> None:
    module = mutation_check.MUTANTS[0].path  # a copy of src/ where that module holds none of its mutants' texts
    (tmp_path / "src" / mutation_check.PKG / module).parent.mkdir(parents=True)
    (tmp_path / "src" / mutation_check.PKG / module).write_text("# the text of no mutant\n")
    problems = mutation_check.check_mutants(tmp_path / "src")
    frame = [m for m in mutation_check.MUTANTS if m.path == module]
    assert frame and sum("occurs 0 times" in p for p in problems) == len(frame)
    assert any("occurs -1 times" in p for p in problems)  # the other modules are missing from the copy
