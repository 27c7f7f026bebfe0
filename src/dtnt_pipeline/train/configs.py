"""Training settings of both stages: the shared optimisation fields and each stage's own."""

from __future__ import annotations

from dataclasses import dataclass

from dtnt_pipeline.bounds import check_fields
from dtnt_pipeline.optimize.settings import DEFAULT_OBJECTIVE, Objective
from dtnt_pipeline.train import DEFAULT_PERTURBATIONS, LABEL_SEARCHES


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
    sets have the model's K; its cell_size_m is set by `train_setpred` to the heatmaps' lattice spacing).

    The label search's own settings (not the objective's): num_perturbations, L, its steps per label;
    label_search "chain" (Algorithm 1's steps) or "independent" (the authors' independent perturbations of the
    head's set); its step `label_step_at(epoch)` = label_step_m x label_step_decay^epoch metres (the authors':
    1 m x 0.9^epoch, independent).

    The other levers of issue 25 part 2 (defaults: the paper's design; docs/setpred_vs_authors.md):
    set_loss_weight multiplies L_set against L_head (the authors' code: 1 / K); head_temperature > 0 trains the
    confidences towards softmax(-cost / temperature) over the heads instead of the best head alone (0: the
    paper's one-hot target).
    """

    epochs: int = 6
    lr_step: int = 1
    label_source: str = "neighbourhood"
    objective: Objective = DEFAULT_OBJECTIVE
    num_perturbations: int = DEFAULT_PERTURBATIONS
    set_loss_weight: float = 1.0
    label_search: str = "chain"
    label_step_m: float = 1.0
    label_step_decay: float = 1.0
    head_temperature: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.label_search not in LABEL_SEARCHES:
            raise ValueError(f"label_search must be one of {LABEL_SEARCHES}, got {self.label_search!r}")

    def label_step_at(self, epoch: int) -> float:
        """The label search's perturbation step (metres) in epoch `epoch` (0-based)."""
        return self.label_step_m * self.label_step_decay ** max(int(epoch), 0)

    @property
    def uses_offline(self) -> bool:
        """Whether the labels need WORK/pseudo_labels (label sources offline and best)."""
        return self.label_source in ("offline", "best")
