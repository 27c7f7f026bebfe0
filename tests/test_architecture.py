"""The package's shape: no import cycle, imports only downwards in the package order, one owner of stage names.

Every module of src/dtnt_pipeline is parsed with `ast`; every import counts, at module level or inside a
function (lazy imports included, `if TYPE_CHECKING:` ones too). The order is the one of docs/developing.md.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

from dtnt_pipeline import workdir

SRC = Path(__file__).resolve().parents[1] / "src" / "dtnt_pipeline"
ROOT = "dtnt_pipeline"

# Each layer may import only from the layers before it (and from itself, within one package or module).
# Packages in the same layer are independent of each other.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("dtnt_pipeline", "errors", "hashing"),  # the version, error types, config/file hashes
    ("bounds",),  # the bounds of every numeric setting (the CLI's option types and the configs' checks)
    ("schemas",),  # every stage's columns, Arrow schema, stage name, schema version
    ("io",),  # file I/O: atomic writes, file names, the shard writer and its record, Arrow helpers
    ("runner",),  # the stage framework: runner, shards, manifests, error records, executors, RunOptions
    ("workdir",),  # WorkDir / Stage: the work-directory layout
    ("runtime",),  # torch device, threads, data-parallel context
    ("raw",),  # dataset readers -> Scenario
    ("synth", "vectors"),  # synthetic scenarios | dtnt preprocess
    ("goals",),  # dtnt sample-goals
    ("model", "optimize", "metrics"),  # torch modules | goal-set optimisers | metrics (numpy)
    ("dataset",),  # reading a work directory for the models
    ("pseudolabel", "train"),  # dtnt pseudo-label | dtnt train-stage1 / train-setpred
    ("predict",),  # selectors + dtnt predict
    ("evaluation", "export"),  # dtnt evaluate / ablation | dtnt export (leaderboard submission files)
    ("viz",),  # figures, dtnt plot, report plots
    ("api",),  # the public Python API (inference, reading stage folders)
    ("cli",),  # the command line
    ("__main__",),  # python -m dtnt_pipeline
)
LAYER_OF = {unit: i for i, layer in enumerate(LAYERS) for unit in layer}

STAGE_NAMES = {stage.name for stage in workdir.STAGES}
STAGE_OWNERS = ("schemas/", "workdir.py")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def _unit(module: str) -> str:
    """The package (or top-level module) a module belongs to: dtnt_pipeline.runner.stage -> runner."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ROOT


def _imports(module: str) -> Iterator[str]:
    """The package's modules that `module` imports (`from pkg import submodule` names the submodule only)."""
    path = MODULES[module]
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name in MODULES)
        elif isinstance(node, ast.ImportFrom):
            base = ".".join([*package[: len(package) - node.level + 1], node.module or ""]).strip(".")
            target = (node.module or "") if not node.level else base
            subs = [f"{target}.{a.name}" for a in node.names]
            yield from (s for s in subs if s in MODULES)
            if target in MODULES and any(s not in MODULES for s in subs):
                yield target


GRAPH = {m: sorted(set(_imports(m)) - {m}) for m in MODULES}


def _cycle(graph: dict[str, list[str]]) -> list[str] | None:
    """One cycle of a directed graph (as a path that returns to its start), or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in graph.get(node, []):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        state[node] = 2
        path.pop()
        return None

    for start in sorted(graph):
        if start not in state and (found := visit(start)):
            return found
    return None


def test_the_graph_sees_lazy_and_relative_imports() -> None:
    """The parser itself: a function-level import and an import of a submodule through its package count."""
    assert "dtnt_pipeline.runner.dask_executor" in GRAPH["dtnt_pipeline.runner.executor"]  # inside make_executor
    assert "dtnt_pipeline.raw.waymo_proto" in GRAPH["dtnt_pipeline.raw.waymo"]  # from dtnt_pipeline.raw import ..
    assert _cycle({"a": ["b"], "b": ["c"], "c": ["a"]}) == ["a", "b", "c", "a"]
    assert _cycle({"a": ["b"], "b": [], "c": ["a"]}) is None


def test_every_package_has_a_place_in_the_order() -> None:
    assert {_unit(m) for m in MODULES} == set(LAYER_OF)


def test_no_module_import_cycle() -> None:
    assert _cycle(GRAPH) is None


def test_no_package_import_cycle() -> None:
    packages: dict[str, set[str]] = {}
    for module, targets in GRAPH.items():
        packages.setdefault(_unit(module), set()).update(_unit(t) for t in targets if _unit(t) != _unit(module))
    assert _cycle({p: sorted(t) for p, t in packages.items()}) is None


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_the_package_order(module: str) -> None:
    unit = _unit(module)
    upward = [t for t in GRAPH[module] if _unit(t) != unit and LAYER_OF[_unit(t)] >= LAYER_OF[unit]]
    assert not upward, f"{module} ({unit}, layer {LAYER_OF[unit]}) imports {upward} from the same or a later layer"


def _docstrings(tree: ast.AST) -> set[int]:
    """ids of the docstring Constant nodes of a module and its classes and functions."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                found.add(id(first.value))
    return found


def _stage_literals(path: Path, strict: bool) -> list[str]:
    """Where a file spells a stage folder name or a schema version.

    Always: `x / "vectors"` path joins and literal arguments of `require_stage(...)` and `Stage(...)`. strict
    (the package's own modules): manifest-like `"schema_version": 1` entries and any other string equal to a
    stage name too, except a dict key (the batch field `goals`) and docstrings. (Tests may write a wrong
    version into a manifest on purpose, and compare against hand-written references.)
    """
    tree = ast.parse(path.read_text(), str(path))
    docs, keys, found = _docstrings(tree), set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            keys.update(id(k) for k in node.keys if k is not None)
            for k, v in zip(node.keys, node.values, strict=True):
                if (
                    strict
                    and isinstance(k, ast.Constant)
                    and k.value == "schema_version"
                    and isinstance(v, ast.Constant)
                ):
                    found.append(f"line {v.lineno}: schema_version {v.value!r}")
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div):
            for side in (node.left, node.right):
                if isinstance(side, ast.Constant) and side.value in STAGE_NAMES:
                    found.append(f"line {side.lineno}: path / {side.value!r}")
        elif isinstance(node, ast.Call):
            name = getattr(node.func, "id", getattr(node.func, "attr", ""))
            if name in ("require_stage", "Stage"):
                literal = [a for a in node.args[1:] if isinstance(a, ast.Constant)]
                found += [f"line {a.lineno}: {name}(..., {a.value!r})" for a in literal]
    if strict:
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and node.value in STAGE_NAMES and id(node) not in docs | keys:
                found.append(f"line {node.lineno}: {node.value!r}")
    return sorted(set(found))


@pytest.mark.parametrize("module", sorted(MODULES))
def test_stage_names_and_versions_are_spelled_only_by_their_owners(module: str) -> None:
    path = MODULES[module]
    if path.relative_to(SRC).as_posix().startswith(STAGE_OWNERS):
        return
    assert _stage_literals(path, strict=True) == []


def test_tests_and_bench_name_stage_folders_through_workdir() -> None:
    repo = SRC.parents[1]
    files = sorted((repo / "tests").rglob("*.py")) + sorted((repo / "bench").rglob("*.py"))
    found = {str(p.relative_to(repo)): hits for p in files if (hits := _stage_literals(p, strict=False))}
    assert found == {}


def test_the_literal_check_finds_what_it_looks_for(tmp_path: Path) -> None:
    sample = tmp_path / "sample.py"
    sample.write_text(
        'def f(work):\n    """Reads work / "vectors"."""\n'
        '    require_stage(work / "goals", "goals", 1)\n'
        '    return {"goals": 1, "schema_version": 2}, "heatmaps"\n'
    )
    assert _stage_literals(sample, strict=False) == [
        "line 3: path / 'goals'",
        "line 3: require_stage(..., 'goals')",
        "line 3: require_stage(..., 1)",
    ]
    assert {"line 4: 'heatmaps'", "line 4: schema_version 2"} <= set(_stage_literals(sample, strict=True))
    assert "line 4: 'goals'" not in _stage_literals(sample, strict=True)  # a dict key


def _lazy_mechanisms(tree: ast.AST) -> list[str]:
    """A module's late-loading devices other than a function-level import: a module `__getattr__` (PEP 562) or
    `importlib.import_module`."""
    found = []
    for node in getattr(tree, "body", []):
        if isinstance(node, ast.FunctionDef) and node.name in ("__getattr__", "__dir__"):
            found.append(f"line {node.lineno}: module {node.name}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr == "import_module":
            found.append(f"line {node.lineno}: import_module")
        elif (
            isinstance(node, ast.ImportFrom)
            and node.module == "importlib"
            and any(a.name == "import_module" for a in node.names)
        ):
            found.append(f"line {node.lineno}: from importlib import import_module")
    return found


def test_one_lazy_import_mechanism_the_function_level_import() -> None:
    """Heavy dependencies load late only through an import inside a function (which the graph above follows),
    never through a module `__getattr__` or `importlib.import_module` (which it cannot see)."""
    found = {m: hits for m, p in MODULES.items() if (hits := _lazy_mechanisms(ast.parse(p.read_text())))}
    assert found == {}
    assert _lazy_mechanisms(ast.parse("import importlib\ndef __getattr__(n):\n    importlib.import_module(n)\n")) == [
        "line 2: module __getattr__",
        "line 3: import_module",
    ]
