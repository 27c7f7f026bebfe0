"""Training settings of both stages: the shared optimisation fields and each stage's own."""

from __future__ import annotations

from dataclasses import dataclass

from dtnt_pipeline.bounds import check_fields
from dtnt_pipeline.optimize.settings import DEFAULT_OBJECTIVE, Objective
from dtnt_pipeline.train import DEFAULT_PERTURBATIONS


@dataclass(frozen=True)
class TrainConfig:
    """Settings every training run has: epochs, batch, step-decayed Adam learning rate, seed, device, shuffle and
    precision (fp32, bf16 or fp16 forward passes, model/precision.py; the losses in fp32)."""

    epochs: int = 16
    batch_size: int = 64
    lr: float = 1e-3
    lr_decay: float = 0.3
    lr_step: int = 5
    seed: int = 0
    device: str = "auto"
    shuffle_buffer: int = 1024
    precision: str = "fp32"

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Stage1TrainConfig(TrainConfig):
    """Stage-1 settings (paper: batch 64, 16 epochs, lr 1e-3 decayed x0.3 every 5 epochs)."""

    loader_workers: int = 0


@dataclass(frozen=True)
class SetpredTrainConfig(TrainConfig):
    """Stage-2 settings (paper: batch 64, 6 epochs, lr 1e-3 x0.3 every epoch, L = 100 perturbations).

    objective: the expected-error objective of the labels and of the best-head choice (its k is not used: the
    sets have the model's K; its cell_size_m is set by `train_setpred` to the heatmaps' lattice spacing);
    num_perturbations: L, the neighbourhood search's steps per label.
    """

    epochs: int = 6
    lr_step: int = 1
    label_source: str = "neighbourhood"
    objective: Objective = DEFAULT_OBJECTIVE
    num_perturbations: int = DEFAULT_PERTURBATIONS
