"""A work directory's samples as a map-style `torch.utils.data.Dataset` (random access, any sampler).

`WorkDirDataset(work_dir)[i]` is one `Sample`: the vectors row and the goals row of sample i (one-row Arrow
tables, every column of both stages), in shard then row order; samples without goals are left out, as in
training. `collate_samples` (also `WorkDirDataset.collate_fn`) turns a list of samples into the `Stage1Batch`
the models take. For training, the streaming loader (dataset/pairs.py) stays the one that bounds memory by a
shuffle buffer; this dataset reads a shard when one of its samples is asked for and keeps `cache_shards` of
them.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from torch.utils.data import Dataset

from dtnt_pipeline.dataset.pairs import open_dataset
from dtnt_pipeline.model.batch import Stage1Batch, collate
from dtnt_pipeline.model.features import FeatureLayout
from dtnt_pipeline.runner.stage_reader import read_shard
from dtnt_pipeline.schemas import goals as gs
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.workdir import GOALS, VECTORS


@dataclass(frozen=True)
class Sample:
    """One sample: its vectors row and its goals row (one-row tables)."""

    sample_id: str
    vectors: pa.Table
    goals: pa.Table


def collate_samples(samples: list[Sample], future_steps: int, layout: FeatureLayout | None = None) -> Stage1Batch:
    """A Stage1Batch of `samples` (futures padded to `future_steps`; default FeatureLayout)."""
    vectors = pa.concat_tables([s.vectors for s in samples])
    goals = pa.concat_tables([s.goals for s in samples])
    return collate(vectors, goals, future_steps, layout or FeatureLayout())


class WorkDirDataset(Dataset[Sample]):
    """The samples of WORK_DIR/vectors + WORK_DIR/goals (both complete; StageError otherwise)."""

    def __init__(self, work_dir: Path | str, *, cache_shards: int = 2, layout: FeatureLayout | None = None) -> None:
        info = open_dataset(Path(work_dir))
        self.pairs = info.pairs
        self.future_steps = info.future_steps
        self.layout = layout or FeatureLayout()
        self._cache: OrderedDict[int, tuple[pa.Table, pa.Table]] = OrderedDict()
        self._cache_shards = max(1, cache_shards)
        shard, vrow, grow = [], [], []
        for k, (vectors_path, goals_path) in enumerate(self.pairs):
            v_ids = read_shard(vectors_path, [vs.SAMPLE_ID], command=VECTORS.command).column(vs.SAMPLE_ID)
            g_ids = read_shard(goals_path, [gs.SAMPLE_ID], command=GOALS.command).column(gs.SAMPLE_ID)
            where = pc.index_in(v_ids, value_set=g_ids).to_numpy(zero_copy_only=False)
            keep = ~np.isnan(where.astype(np.float64))
            shard.append(np.full(int(keep.sum()), k))
            vrow.append(np.flatnonzero(keep))
            grow.append(where[keep].astype(np.int64))
        self._shard, self._vrow, self._grow = (np.concatenate(a) if a else np.zeros(0, np.int64)
                                               for a in (shard, vrow, grow))  # fmt: skip

    def __len__(self) -> int:
        return len(self._shard)

    def _tables(self, k: int) -> tuple[pa.Table, pa.Table]:
        if k in self._cache:
            self._cache.move_to_end(k)
            return self._cache[k]
        tables = (read_shard(self.pairs[k][0], command=VECTORS.command),
                  read_shard(self.pairs[k][1], command=GOALS.command))  # fmt: skip
        self._cache[k] = tables
        while len(self._cache) > self._cache_shards:
            self._cache.popitem(last=False)
        return tables

    def __getitem__(self, index: int) -> Sample:
        if not -len(self) <= index < len(self):
            raise IndexError(f"sample {index} of {len(self)}")
        index %= len(self)
        vectors, goals = self._tables(int(self._shard[index]))
        row_v = vectors.slice(int(self._vrow[index]), 1)
        return Sample(row_v.column(vs.SAMPLE_ID)[0].as_py(), row_v, goals.slice(int(self._grow[index]), 1))

    @property
    def collate_fn(self) -> functools.partial[Stage1Batch]:
        """`collate_samples` with this dataset's future length and layout (for `DataLoader(collate_fn=...)`)."""
        return functools.partial(collate_samples, future_steps=self.future_steps, layout=self.layout)
