"""--config FILE: a run replayed from the _config.yaml it wrote gives the same manifest config hash; the command
line overrides the file; unknown keys, bad files and unknown suffixes are one error naming the problem."""

from __future__ import annotations

import json
from pathlib import Path

import click
import pytest
import torch
import yaml

from dtnt_pipeline.cli import main
from dtnt_pipeline.cli.config_file import CONFIG_TARGETS, _plain, _simple_yaml, read_config
from dtnt_pipeline.io.naming import CONFIG_FILE
from dtnt_pipeline.workdir import WorkDir
from tests.support import invoke

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _manifest(stage_dir: Path) -> dict:
    return json.loads((stage_dir / "_manifest.json").read_text())


@pytest.fixture(scope="module")
def first(av1_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run with non-default options: preprocess (window, shard rows) then sample-goals (spacing, radius, region)."""
    work = tmp_path_factory.mktemp("config_first")
    csvs = sorted((av1_dir / "forecasting_sample").rglob("*.csv"))[:4]
    args = ["preprocess", "--format", "argoverse1", "--map-dir", str(av1_dir / "map_files"), "--data", str(work),
            "--window-m", "60", "--shard-rows", "3"] + [a for c in csvs for a in ("--input", str(c))]  # fmt: skip
    code, text = invoke(args)
    assert code == 0, text
    code, text = invoke(["sample-goals", "--data", str(work), "--spacing-m", "1.5", "--radius-m", "2.5",
                         "--region", "both"])  # fmt: skip
    assert code == 0, text
    return work


def test_the_written_file_holds_the_resolved_options(first: Path) -> None:
    written = yaml.safe_load((WorkDir(first).vectors / CONFIG_FILE).read_text())
    assert written["window-m"] == 60.0 and written["shard-rows"] == 3 and len(written["input"]) == 4
    assert written["data"] == str(first.absolute()) and "overwrite" not in written and "shard-index" not in written
    goals = (WorkDir(first).goals / CONFIG_FILE).read_text()
    assert _simple_yaml(goals, Path("x.yaml")) == yaml.safe_load(goals)  # readable without PyYAML too
    assert yaml.safe_load(goals)["region"] == "both"


def test_paths_are_written_as_the_stages_record_them(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Absolute, symlinks kept (a link resolved here but not in the manifest changed a replay's config hash)."""
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    monkeypatch.chdir(tmp_path)
    assert _plain(Path("link")) == str(tmp_path / "link")
    assert _plain((Path("link"), Path("real"))) == [str(tmp_path / "link"), str(tmp_path / "real")]


def test_a_replayed_run_has_the_same_config_hash(first: Path, tmp_path: Path) -> None:
    for command, stage in (("preprocess", "vectors"), ("sample-goals", "goals")):
        config = getattr(WorkDir(first), stage) / CONFIG_FILE
        code, text = invoke([command, "--config", str(config), "--data", str(tmp_path)])
        assert code == 0, text
        old, new = _manifest(getattr(WorkDir(first), stage)), _manifest(getattr(WorkDir(tmp_path), stage))
        assert new["config_hash"] == old["config_hash"] and new["config"] == old["config"]
        assert new["counts"]["rows"] == old["counts"]["rows"] == 4
    assert _manifest(WorkDir(tmp_path).goals)["config"]["spacing_m"] == 1.5


def test_the_command_line_overrides_the_file_and_toml_works(first: Path, tmp_path: Path) -> None:
    (tmp_path / "goals.toml").write_text('spacing_m = 1.5\nregion = "polygon"\nradius-m = 2.0\n')
    work = tmp_path / "w"
    WorkDir(work).vectors.parent.mkdir()
    WorkDir(work).vectors.symlink_to(WorkDir(first).vectors)
    code, text = invoke(["sample-goals", "--config", str(tmp_path / "goals.toml"), "--data", str(work),
                         "--spacing-m", "2.0"])  # fmt: skip
    assert code == 0, text
    config = _manifest(WorkDir(work).goals)["config"]
    assert (config["spacing_m"], config["region"], config["radius_m"]) == (2.0, "polygon", 2.0)


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("a.yaml", "spacing-m: 1.0\nbogus_key: 3\n", "unknown key 'bogus_key' for `dtnt sample-goals`"),
        ("a.yaml", "- 1\n- 2\n", "expected a mapping of option names to values"),
        ("a.yaml", "spacing-m: [1.0\n", "not valid YAML"),
        ("a.toml", "spacing_m = \n", "not valid TOML"),
        ("a.json", "{", "not valid JSON"),
        ("a.ini", "x=1", "expected a .yaml, .yml, .toml, .json file"),
        ("a.yaml", "spacing-m: fast\n", "'fast' is not a number"),
    ],
)
def test_bad_config_files_are_one_error(first: Path, tmp_path: Path, name: str, content: str, message: str) -> None:
    (tmp_path / name).write_text(content)
    code, text = invoke(["sample-goals", "--config", str(tmp_path / name), "--data", str(first)])
    assert code == 2 and message in text, text
    assert name in text or "fast" in text


def test_without_pyyaml_the_written_form_still_reads(tmp_path: Path) -> None:
    assert _simple_yaml('# c\n\nspacing-m: 1.5\ninput: ["a", "b"]\nscheduler: null\n', tmp_path / "c.yaml") == {
        "spacing-m": 1.5, "input": ["a", "b"], "scheduler": None}  # fmt: skip
    with pytest.raises(click.BadParameter, match=r"line 1: .*install PyYAML"):
        _simple_yaml("spacing-m: 1.5 # a comment\n", tmp_path / "c.yaml")
    with pytest.raises(click.BadParameter, match="no 'key: value'"):
        _simple_yaml("just words\n", tmp_path / "c.yaml")


def test_null_means_the_default_and_both_spellings_are_keys(tmp_path: Path) -> None:
    (tmp_path / "c.yaml").write_text("spacing_m: 1.25\nradius-m: null\nmax_error_rate: 0.1\n")
    assert read_config(tmp_path / "c.yaml", main.commands["sample-goals"]) == {"spacing_m": 1.25, "max_error_rate": 0.1}


def test_every_command_takes_config_and_every_target_names_real_options() -> None:
    for name, command in main.commands.items():
        assert any(p.name == "config_file" for p in command.params), name
    for name, target in CONFIG_TARGETS.items():
        params = {str(p.name): "x" for p in main.commands[name].params}
        assert target(params).name.endswith(CONFIG_FILE), name


def test_a_trainer_replays_from_its_written_config(first: Path, tmp_path: Path) -> None:
    args = ["train-stage1", "--data", str(first), "--out", str(tmp_path / "a"), "--epochs", "1", "--batch-size",
            "2", "--hidden", "8", "--lr", "0.002", "--device", "cpu"]  # fmt: skip
    code, text = invoke(args)
    assert code == 0, text
    code, text = invoke(["train-stage1", "--config", str(tmp_path / "a" / CONFIG_FILE), "--out", str(tmp_path / "b")])
    assert code == 0, text
    a, b = (torch.load(tmp_path / run / "model.pt", weights_only=False) for run in ("a", "b"))
    assert a["train_config"] == b["train_config"] and a["model_config"] == b["model_config"]
    assert b["train_config"]["lr"] == 0.002 and b["model_config"]["hidden"] == 8
    assert all(torch.equal(a["state_dict"][k], b["state_dict"][k]) for k in a["state_dict"])  # same run, same weights


def test_pseudo_label_replays_its_nested_objective_and_budget(first: Path, tmp_path: Path) -> None:
    """The manifest's config holds the objective and the budget nested (issue 26); `_config.yaml` holds the
    options, so the replay into another work directory rebuilds the same objective, budget, method and rows."""
    import shutil

    from dtnt_pipeline.schemas import pseudo_labels as PL
    from tests.support import same_table, stage_rows

    for name in ("a", "b"):
        for stage in (WorkDir(first).vectors, WorkDir(first).goals):
            shutil.copytree(stage, tmp_path / name / stage.name)
    code, text = invoke(["train-stage1", "--data", str(tmp_path / "a"), "--out", str(tmp_path / "s1"), "--epochs",
                         "1", "--batch-size", "2", "--hidden", "8", "--device", "cpu"])  # fmt: skip
    assert code == 0, text
    stage1 = str(tmp_path / "s1" / "model.pt")
    code, text = invoke(["pseudo-label", "--data", str(tmp_path / "a"), "--checkpoint", stage1, "--max-evals", "50",
                         "--k", "4", "--mr-weight", "0.5", "--device", "cpu"])  # fmt: skip
    assert code == 0, text
    written = WorkDir(tmp_path / "a").pseudo_labels / CONFIG_FILE
    code, text = invoke(["pseudo-label", "--config", str(written), "--data", str(tmp_path / "b")])
    assert code == 0, text
    old, new = (_manifest(WorkDir(tmp_path / n).pseudo_labels)["config"] for n in ("a", "b"))
    assert old["objective"] == new["objective"] and old["objective"]["k"] == 4 and old["objective"]["mr_weight"] == 0.5
    assert old["objective"]["cell_size_m"] == 1.5  # the goals' spacing (the `first` run's --spacing-m)
    assert old["budget"] == new["budget"] == {"time_ms": None, "max_evals": 50, "seed": 0}
    assert old["method"] == new["method"] == "default"
    rows = [stage_rows(WorkDir(tmp_path / n).pseudo_labels).drop_columns([PL.TIME_MS]) for n in ("a", "b")]
    assert rows[0].num_rows == 4 and same_table(*rows)  # all but the time each search took
