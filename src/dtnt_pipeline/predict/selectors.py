"""Goal selection from a batch of heatmaps: the set predictor, the offline optimiser or NMS; goal probabilities.

The heatmaps are a `goals.heatmap.HeatmapBatch` (the cells the heatmaps stage stores, made by
`dataset.stage1_heatmaps.build_heatmaps`): padded goals (B, N, 2) metres (normalised frame), probs (B, N) (the
stage-1 lane-filtered probabilities), mask (B, N) (real cells). Every selector returns goals (B, K, 2) metres
and probabilities (B, K) summing to 1:

- setpred and optimize: the heatmap mass "explained" by each goal: every heatmap goal within `radius_m`
  (2 m, the miss threshold) of the set counts for its nearest selected goal; the masses are renormalised
  (uniform when the set explains no mass). So the probability of a trajectory is the heatmap's estimate of
  the chance that it is the one that hits.
- nms: the heatmap probabilities of the selected goals, renormalised.
A sample with fewer than K usable goals (NMS) repeats its most probable goal with probability 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from dtnt_pipeline.bounds import check_fields
from dtnt_pipeline.goals.heatmap import HeatmapBatch
from dtnt_pipeline.model.setpred_heads import choose_heads
from dtnt_pipeline.model.setpred_net import GoalSetPredictor
from dtnt_pipeline.optimize.api import optimize_goal_set, refine_goal_set
from dtnt_pipeline.optimize.settings import (
    DEFAULT_BUDGET,
    DEFAULT_OBJECTIVE,
    DEFAULT_SEED,
    Budget,
    Objective,
    split_settings,
)
from dtnt_pipeline.predict.nms import nms_select_batch
from dtnt_pipeline.pseudolabel.goal_sets import sample_seed

SELECTORS = ("setpred", "optimize", "nms")


@dataclass(frozen=True)
class Selector:
    """One goal-selection method and its settings.

    name: "setpred" | "optimize" | "nms"; objective: k, the goals per set (setpred: the model's K), and for
    optimize and `head_choice="refined"` what the optimiser minimises, its cell_size_m the goals' lattice
    spacing (`dtnt predict`, `dtnt ablation` and `api.Model.predict` set it from the goals manifest);
    budget: the optimiser's per-sample budget (optimize only; None there means DEFAULT_BUDGET; the seed is
    mixed with the sample id); nms_threshold_m: NMS radius, metres; radius_m: the radius of the goal
    probabilities (see the module docstring); head_choice: setpred's "confidence" (the paper's), "heatmap" or
    "refined" (select_setpred).
    """

    name: str
    objective: Objective = DEFAULT_OBJECTIVE
    budget: Budget | None = None
    nms_threshold_m: float = 2.0
    radius_m: float = 2.0
    head_choice: str = "confidence"

    def __post_init__(self) -> None:
        check_fields(self)
        if self.name != "optimize" and self.budget is not None:
            raise ValueError(f"only the optimize selector has a search budget, not {self.name!r}")
        if self.name == "optimize" and self.budget is None:
            object.__setattr__(self, "budget", DEFAULT_BUDGET)

    @property
    def k(self) -> int:
        """Goals per set."""
        return self.objective.k

    @property
    def search_budget(self) -> Budget:
        """The optimize selector's budget (ValueError for another selector)."""
        if self.budget is None:
            raise ValueError(f"the {self.name!r} selector has no search budget")
        return self.budget

    @property
    def label(self) -> str:
        """A short name for tables: setpred, optimize(mr=1), nms(2.0 m)."""
        if self.name == "optimize":
            return f"optimize(mr={self.objective.mr_weight:g})"
        if self.name == "nms":
            return f"nms({self.nms_threshold_m:g} m)"
        return self.name if self.head_choice == "confidence" else f"{self.name}(heads: {self.head_choice})"


def make_selector(name: str, **settings: Any) -> Selector:
    """A Selector from settings by name (`api.Model.selector`): the objective's (k, mr_weight,
    miss_threshold_m, ...), the optimize selector's budget (time_ms, max_evals, seed: combined by
    `Budget.from_options`, the command line's rule) and the Selector's own (nms_threshold_m, radius_m,
    head_choice). ValueError for budget settings given to another selector."""
    objective, budget, rest = split_settings(settings)
    if name != "optimize":
        if budget:
            raise ValueError(f"{', '.join(sorted(budget))}: only the optimize selector has a search budget")
        return Selector(name, Objective(**objective), None, **rest)
    search = Budget.from_options(budget.get("time_ms"), budget.get("max_evals"), budget.get("seed", DEFAULT_SEED))
    return Selector(name, Objective(**objective), search, **rest)


def explained_mass(heat: HeatmapBatch, goals: torch.Tensor, radius_m: float) -> torch.Tensor:
    """(B, K) probabilities: heatmap mass within radius_m of each goal (B, K, 2) metres, each heatmap goal
    counted for its nearest goal, renormalised (uniform where none is explained)."""
    dist = torch.cdist(heat.goals.to(goals.dtype), goals)  # (B, N, K)
    nearest_d, nearest = dist.min(dim=2)
    weight = torch.where(heat.mask & (nearest_d <= radius_m), heat.probs, torch.zeros_like(heat.probs))
    mass = torch.zeros(goals.shape[:2], dtype=weight.dtype, device=goals.device).scatter_add(1, nearest, weight)
    total = mass.sum(dim=1, keepdim=True)
    uniform = torch.full_like(mass, 1.0 / goals.shape[1])
    return torch.where(total > 0, mass / total.clamp_min(1e-30), uniform)


def select_setpred(
    model: GoalSetPredictor, heat: HeatmapBatch, selector: Selector
) -> tuple[torch.Tensor, torch.Tensor]:
    """The chosen head's goals (B, K, 2) metres (the most confident, or per selector.head_choice; "refined":
    the heatmap's choice improved by `refine_sets`) and their explained-mass probabilities (B, K)."""
    refined = selector.head_choice == "refined"
    with torch.no_grad():
        pred = model.predict(heat.goals, heat.probs, heat.mask)
        how = "heatmap" if refined else selector.head_choice
        goals = choose_heads(pred, heat.goals, heat.probs, heat.mask, how, selector.radius_m)
    if refined:
        goals = refine_sets(goals, heat, selector)
    return goals, explained_mass(heat, goals, selector.radius_m)


def refine_sets(goals: torch.Tensor, heat: HeatmapBatch, selector: Selector) -> torch.Tensor:
    """(B, K, 2) metres: each sample's set (B, K, 2) improved by optimize.refine_goal_set (the default
    optimiser's local moves on selector.objective, REFINE_EVALS grid evaluations; deterministic). The
    heatmaps are copied to the host once per batch; samples without goals keep their set."""
    out = goals.detach().cpu().numpy().astype(np.float64)
    all_goals, all_probs, all_mask = heat.on_host()
    for b in range(len(out)):
        keep = all_mask[b]
        if keep.any():
            out[b] = refine_goal_set(out[b], all_goals[b][keep], all_probs[b][keep], selector.objective).goals
    return torch.from_numpy(out).to(device=goals.device, dtype=goals.dtype)


def select_optimize(heat: HeatmapBatch, selector: Selector) -> tuple[torch.Tensor, torch.Tensor]:
    """The offline optimiser's set per sample (numpy, one call per sample, seeded by sample id).

    The heatmaps are copied to the host once per batch (three copies), not once per sample.
    """
    out = np.zeros((len(heat.sample_ids), selector.k, 2))
    budget = selector.search_budget
    all_goals, all_probs, all_mask = heat.on_host()
    for b, sid in enumerate(heat.sample_ids):
        keep = all_mask[b]
        if not keep.any():
            continue  # no goal: nothing to optimise (the predictor drops the sample)
        result = optimize_goal_set(all_goals[b][keep], all_probs[b][keep], selector.objective,
                                   budget.with_seed(sample_seed(budget.seed, sid)))  # fmt: skip
        out[b] = result.goals
    goals = torch.from_numpy(out).to(device=heat.goals.device, dtype=torch.float32)
    return goals, explained_mass(heat, goals, selector.radius_m)


def select_nms(heat: HeatmapBatch, selector: Selector) -> tuple[torch.Tensor, torch.Tensor]:
    """Greedy NMS goals (B, K, 2) metres and their renormalised heatmap probabilities (B, K)."""
    goals, probs, mask = heat.on_host()
    picked = nms_select_batch(goals, probs, k=selector.k, threshold_m=selector.nms_threshold_m, valid=mask)
    if goals.shape[1] == 0:
        return heat.goals.new_zeros((len(picked), selector.k, 2)), heat.goals.new_full(picked.shape, 1 / selector.k)
    top = np.argmax(np.where(mask, probs, -np.inf), axis=1)
    index = np.where(picked >= 0, picked, top[:, None])
    chosen = np.take_along_axis(goals, index[..., None], axis=1)
    p = np.where(picked >= 0, np.take_along_axis(probs, index, axis=1), 0.0)
    total = p.sum(axis=1, keepdims=True)
    p = np.where(total > 0, p / np.where(total > 0, total, 1.0), 1.0 / selector.k)
    device = heat.goals.device
    return torch.from_numpy(chosen).float().to(device), torch.from_numpy(p).float().to(device)


def select_goals(
    heat: HeatmapBatch, selector: Selector, model: GoalSetPredictor | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Goals (B, K, 2) metres and probabilities (B, K) of `selector` (setpred needs `model`)."""
    if selector.name == "setpred":
        if model is None:
            raise ValueError("the setpred selector needs a set-predictor checkpoint")
        return select_setpred(model, heat, selector)
    if selector.name == "optimize":
        return select_optimize(heat, selector)
    if selector.name == "nms":
        return select_nms(heat, selector)
    raise ValueError(f"selector must be one of {SELECTORS}, got {selector.name!r}")
