"""vectors/run.map_warning_records and the id-clash message of vectors/duplicates.py."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.synth.run import SynthConfig, run_synth
from dtnt_pipeline.vectors.duplicates import refuse_id_clashes
from dtnt_pipeline.vectors.run import PreprocessConfig, map_warning_records, run_preprocess
from dtnt_pipeline.workdir import WorkDir

BAD_LANE = '  <way lane_id="{}">\n    <nd ref="9999999" />\n  </way>\n'


def _maps(tmp_path: Path) -> Path:
    raw = tmp_path / "raw"
    run_synth(SynthConfig(format="argoverse1", num_scenarios=2, out_dir=str(raw), seed=5, num_futures=2))
    return raw


def test_each_maps_warnings_once_as_records_of_the_map(tmp_path: Path) -> None:
    maps = _maps(tmp_path) / "map_files"
    paths = sorted(maps.glob("*.xml"))
    text = paths[0].read_text()
    paths[0].write_text(text.replace("</ArgoverseVectorMap>", BAD_LANE.format(880001) + "</ArgoverseVectorMap>"))
    broken = maps / "pruned_argoverse_BAD_99999_vector_map.xml"
    broken.write_text("<ArgoverseVectorMap><node")  # not XML: left to the scenarios that need it
    cities = {p.name.split("_")[2]: str(p) for p in [*paths, broken]}
    records = map_warning_records(cities)
    assert [(r.path, r.kind, r.skipped, r.scenario_id) for r in records] == [(str(paths[0]), "bad_lane", False, None)]
    assert "880001" in records[0].reason


def test_a_sample_id_twice_in_one_file_says_so(tmp_path: Path) -> None:
    raw = _maps(tmp_path)
    work = tmp_path / "work"
    run_preprocess(PreprocessConfig("argoverse1", (str(raw / "data"),), str(raw / "map_files")), work,
                   RunOptions(progress=False))  # fmt: skip
    vectors = WorkDir(work).vectors
    shard = next(vectors.glob("part-*.parquet"))
    table = pq.read_table(shard)
    doubled = pa.concat_tables([table, table.slice(0, 1)])
    pq.write_table(doubled, shard)
    with pytest.raises(StageError) as info:
        refuse_id_clashes(vectors)
    source = table.column("source_path")[0].as_py()
    assert f"comes twice in {source} " in str(info.value) and "two different scenarios" not in str(info.value)
