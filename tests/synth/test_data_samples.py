"""data_samples/ is what `data_samples/make_samples.sh` makes with today's generator (its README says byte for byte):
the Argoverse 1 set is made again here and compared file by file."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq

from dtnt_pipeline.synth.run import SynthConfig, run_synth

SAMPLES = Path(__file__).resolve().parents[2] / "data_samples"


def test_the_argoverse1_samples_are_todays_generator_output(tmp_path: Path) -> None:
    # the arguments of make_samples.sh: --scenarios 16 --seed 0 --futures 256 --stats
    run_synth(SynthConfig("argoverse1", 16, str(tmp_path), seed=0, num_futures=256, stats=True))
    shipped = SAMPLES / "argoverse1"
    made = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    assert made == sorted(p.relative_to(shipped) for p in shipped.rglob("*") if p.is_file())
    stale = [
        str(p) for p in made if p.suffix != ".parquet" and (tmp_path / p).read_bytes() != (shipped / p).read_bytes()
    ]
    assert stale == [], "data_samples/ is stale: run bash data_samples/make_samples.sh"
    assert pq.read_table(tmp_path / "truth.parquet").equals(pq.read_table(shipped / "truth.parquet"))
