"""The public Python API for inference and reading stage folders (docs/python_api.md).

A small, typed layer over `predict.run` (the code `dtnt predict` runs) and `runner.manifest`::

    from dtnt_pipeline.api import load_model, read_stage

    model = load_model("runs/setpred/model.pt", device="cpu")     # a set-predictor or a stage-1 model.pt
    for p in model.predict("work/val"):                           # every sample of a work directory
        p.trajectories_m, p.probabilities                         # (K, T, 2) world frame, metres; (K,)
    model.predict_file("work/val", "predictions.parquet")         # what `dtnt predict` writes
    samples = [model.dataset("work/val")[i] for i in range(4)]    # WorkDirDataset with the model's layout
    pred = model.predict_batch(model.batch(samples))              # a Stage1Batch -> normalised frame
    world = to_world(pred, frames(samples))                       # each sample's world frame

`read_stage(dir)` reads a stage folder after checking its manifest (the shards it lists are the valid ones);
`stage_glob(dir)` is the glob other readers need (polars, DuckDB: docs/data_formats.md).

The commands after sample-goals are typed functions too, the ones the command line calls::

    train_stage1(work, run, Stage1TrainConfig(epochs=16), Stage1Config(hidden=128))      # -> TrainResult
    run_pseudo_label(work, "runs/stage1/model.pt", Objective(k=6), Budget.from_options(None, 20000))
    train_setpred(work, "runs/stage1/model.pt", run2, SetpredTrainConfig(), SetPredictorConfig())
    predict(work, "runs/setpred/model.pt", "predictions.parquet", PredictConfig())          # -> PredictResult
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from dtnt_pipeline.dataset.work_dataset import Sample, WorkDirDataset, collate_samples
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.spacing import lattice_spacing_m
from dtnt_pipeline.model.batch import Stage1Batch
from dtnt_pipeline.model.precision import parse_precision
from dtnt_pipeline.model.setpred_net import SetPredictorConfig
from dtnt_pipeline.model.stage1_net import Stage1Config
from dtnt_pipeline.optimize.settings import Budget, Objective
from dtnt_pipeline.predict.run import (
    BatchPrediction,
    PredictConfig,
    Predictor,
    PredictResult,
    check_selector,
    iter_batches,
    open_data,
    predict,
    to_world_frame,
)
from dtnt_pipeline.predict.selectors import SELECTORS, Selector, make_selector
from dtnt_pipeline.pseudolabel.run import PseudoLabelResult, run_pseudo_label
from dtnt_pipeline.runner.manifest import read_manifest
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runtime.device import resolve_device
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.train.configs import SetpredTrainConfig, Stage1TrainConfig
from dtnt_pipeline.train.setpred_trainer import train_setpred
from dtnt_pipeline.train.stage1_trainer import TrainResult, train_stage1
from dtnt_pipeline.workdir import STAGES, WorkDir

__all__ = [
    "SELECTORS",
    "BatchPrediction",
    "Budget",
    "Model",
    "Objective",
    "PredictConfig",
    "PredictResult",
    "Prediction",
    "PseudoLabelResult",
    "RunOptions",
    "Sample",
    "Selector",
    "SetPredictorConfig",
    "SetpredTrainConfig",
    "Stage1Batch",
    "Stage1Config",
    "Stage1TrainConfig",
    "StageError",
    "TrainResult",
    "WorkDir",
    "WorkDirDataset",
    "frames",
    "load_model",
    "predict",
    "read_stage",
    "run_pseudo_label",
    "stage_glob",
    "to_world",
    "train_setpred",
    "train_stage1",
]

Frames = Mapping[str, tuple[float, float, float]]  # sample_id -> (origin_x_m, origin_y_m, theta_rad), world


@dataclass(frozen=True)
class Prediction:
    """One sample's prediction, world frame: K trajectories of T steps, their probabilities and goals."""

    sample_id: str
    scenario_id: str
    track_id: str
    trajectories_m: np.ndarray  # (K, T, 2) float64 metres, world frame
    probabilities: np.ndarray  # (K,) float64, summing to 1
    goals_m: np.ndarray  # (K, 2) float64 metres, world frame (the trajectories' intended endpoints)


class Model:
    """A loaded model.pt for inference: stage 1, the set predictor when the file has one, a goal selector."""

    def __init__(self, predictor: Predictor, checkpoint: Path, precision: str = "fp32") -> None:
        self.predictor = predictor
        self.checkpoint = checkpoint  # the model.pt it was loaded from
        self.precision = precision  # fp32, bf16 or fp16: the forward passes (model/precision.py)
        predictor.precision = parse_precision(precision)

    @property
    def k(self) -> int:
        """The number of trajectories per sample by default: the set predictor's K, else 6."""
        return self.predictor.default_k()

    @property
    def future_steps(self) -> int:
        """T, the future steps of every trajectory (the dataset the model was trained on)."""
        return int(self.predictor.stage1.config.future_steps)

    def selector(self, name: str | None = None, **settings: Any) -> Selector:
        """A goal selector this model can serve: ``setpred`` (the default when the file has a set predictor),
        ``optimize`` or ``nms``, with settings by name: the objective's (k, mr_weight, miss_threshold_m, ...),
        the optimize selector's budget (time_ms, max_evals, seed: combined as on the command line,
        `optimize.settings.Budget.from_options`) and `predict.selectors.Selector`'s own (nms_threshold_m,
        radius_m, head_choice). StageError for one it cannot serve."""
        default = "setpred" if self.predictor.setpred is not None else "optimize"
        chosen = make_selector(name or default, **{"k": self.k, **settings})
        check_selector(self.predictor, chosen)
        return chosen

    def dataset(self, data_dir: Path | str) -> WorkDirDataset:
        """A work directory's samples as a torch Dataset, featurised with this model's layout."""
        return WorkDirDataset(data_dir, layout=self.predictor.stage1.config.layout)

    def batch(self, samples: list[Sample]) -> Stage1Batch:
        """The Stage1Batch of `samples` for this model (its future length and feature layout)."""
        return collate_samples(samples, self.future_steps, self.predictor.stage1.config.layout)

    def predict_batch(self, batch: Stage1Batch, selector: Selector | None = None) -> BatchPrediction:
        """Predictions of one batch in the samples' normalised frames (`BatchPrediction.to_world` for the
        world frame). Samples without goal candidates are left out of the result."""
        chosen = selector or self.selector()
        return self.predictor.predict_batch(batch, [chosen])[chosen]

    def predict(
        self, data_dir: Path | str, selector: Selector | None = None, *, batch_size: int = 64
    ) -> Iterator[Prediction]:
        """Every sample of a work directory (vectors/ + goals/), in shard order, world frame; StageError when
        the data does not fit the model. Samples without goal candidates are skipped, as `dtnt predict` does."""
        info = open_data(self.predictor, Path(data_dir))
        given = selector or self.selector()
        spacing = lattice_spacing_m(Path(data_dir))
        chosen = dataclasses.replace(given, objective=given.objective.on_lattice(spacing))
        config = self.predictor.stage1.config
        for item in iter_batches(info, batch_size, config.future_steps, config.layout):
            pred = to_world_frame(self.predict_batch(item.batch, chosen), item.frames)
            for b, sid in enumerate(pred.sample_ids):
                scenario, track = item.ids[sid]
                yield Prediction(sid, scenario, track, pred.trajectories[b], pred.probs[b], pred.goals[b])

    def predict_file(
        self, data_dir: Path | str, out: Path | str, selector: Selector | None = None, *, batch_size: int = 64
    ) -> PredictResult:
        """Write predictions.parquet exactly as `dtnt predict` does (checked, fingerprinted, atomic; its shards in
        OUT.shards/); returns its counts and timings."""
        config = PredictConfig(selector=selector or self.selector(), batch_size=batch_size,
                               device=str(self.predictor.device), min_prob=self.predictor.min_prob,
                               precision=self.precision)  # fmt: skip
        return predict(Path(data_dir), self.checkpoint, Path(out), config)

    @classmethod
    def load(cls, checkpoint: Path | str, device: str = "auto", precision: str = "fp32") -> Model:
        """A set-predictor model.pt (train-setpred) or a stage-1 model.pt (train-stage1); StageError when the file
        is neither. device: auto, cpu, cuda or cuda:N; precision: fp32, bf16 or fp16 (the forward passes)."""
        return cls(Predictor.load(Path(checkpoint), resolve_device(device)), Path(checkpoint), precision)


def load_model(checkpoint: Path | str, device: str = "auto", precision: str = "fp32") -> Model:
    """`Model.load`: a model.pt ready for inference."""
    return Model.load(checkpoint, device, precision)


def frames(samples: list[Sample]) -> dict[str, tuple[float, float, float]]:
    """sample_id -> (origin_x_m, origin_y_m, theta_rad) of each sample: what `to_world` needs."""
    out = {}
    for sample in samples:
        row = sample.vectors.select([vs.ORIGIN_X_M, vs.ORIGIN_Y_M, vs.THETA_RAD]).to_pylist()[0]
        out[sample.sample_id] = (row[vs.ORIGIN_X_M], row[vs.ORIGIN_Y_M], row[vs.THETA_RAD])
    return out


def to_world(pred: BatchPrediction, sample_frames: Frames) -> BatchPrediction:
    """`pred` (normalised frames) with its trajectories and goals in each sample's world frame."""
    return to_world_frame(pred, dict(sample_frames))


def read_stage(stage_dir: Path | str, columns: list[str] | None = None) -> pa.Table:
    """Every row of a stage folder (vectors/, goals/, heatmaps/, pseudo_labels/) as one Arrow table, read only
    from the shards its manifest lists, each verified (runner/stage_reader.open_stage: complete manifest of this
    version, size, schema, columns, content hash; StageError naming the file and the fix otherwise)."""
    stage_dir = Path(stage_dir)
    manifest = read_manifest(stage_dir)
    stage = {s.name: s for s in STAGES}.get(str(manifest.get("stage"))) if manifest else None
    if stage is None:
        raise StageError(f"{stage_dir} has no stage manifest (_manifest.json): is it a stage folder of a work dir?")
    return stage.open(stage_dir, columns or ()).read_table(columns)


def stage_glob(stage_dir: Path | str) -> str:
    """The glob of a stage folder's shards, ``DIR/part-*.parquet``: what polars and DuckDB need (they do not skip
    the ``_manifest.json`` / ``_errors`` sidecars when given the folder)."""
    return f"{Path(stage_dir)}/part-*.parquet"
