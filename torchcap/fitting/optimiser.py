"""Batched fits with per-row stopping: ``B`` rows (hulls, starts) fitted at once, by Adam or, near the answer, by
Levenberg-Marquardt (``FitConfig.optimiser``, :mod:`torchcap.fitting.lm`).

A row stops once its objective has not fallen below ``(1 - rel_tol)`` times its best value for
``patience`` consecutive steps, or at ``max_iterations``; stopped rows keep their best posture while
the others go on, and the objective is evaluated for the running rows only. After every step the
posture is projected onto the joint limits. Fits run with PyTorch's deterministic kernels
(:func:`deterministic`).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, replace

import torch

from torchcap.errors import TorchcapError
from torchcap.fitting.config import FitConfig
from torchcap.fitting.lm import lm_stage
from torchcap.fitting.objectives import FrameLoss, get
from torchcap.fitting.targets import FitTargets, repeat_targets


@dataclass
class FitResult:
    """Outcome of one batched fit."""

    poses: torch.Tensor  # (B, 32) float64
    objective_D: torch.Tensor  # (B,) the paper's D (sum over centres) at the result
    iterations: torch.Tensor  # (B,) steps taken by each row
    loss: torch.Tensor  # (B,) the minimised per-row objective at the result
    recoveries: torch.Tensor | None = None  # (B,) long: a lost limb re-fitted at this frame (tracking only)
    hypotheses: torch.Tensor | None = None  # (B,) long: postures the row kept at this frame (tracking only)


@contextmanager
def deterministic():
    """Run with PyTorch's deterministic kernels, restoring the caller's setting afterwards.

    With two threads the default CPU kernels of the per-row sums and of the gathers' backward
    accumulate in a run-dependent order; the tracker amplifies those last-bit differences into
    different postures, so fits always run deterministically (tested across processes).
    """
    before, warn_only = (torch.are_deterministic_algorithms_enabled(),
                         torch.is_deterministic_algorithms_warn_only_enabled())
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before, warn_only=warn_only)


def fit(body, init: torch.Tensor, targets: FitTargets, config: FitConfig = FitConfig(),
        first: bool = False, prior: torch.Tensor | None = None) -> FitResult:
    """Fit ``B`` rows at once with Adam (see :func:`_fit`); deterministic (:func:`deterministic`)."""
    with deterministic():
        return _fit(body, init, targets, config, first, prior)


def temporal_cost(body, poses: torch.Tensor, prior_ends: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``(R,)`` the temporal prior (:attr:`FitConfig.temporal`): ``weight`` ``(R,)`` times the mean squared distance
    of the segment axes' end points of ``poses`` ``(R, P)`` from ``prior_ends`` ``(R, J, 3)``."""
    return weight * (body(poses).ends - prior_ends).pow(2).sum(-1).mean(-1)


def _fit(body, init: torch.Tensor, targets: FitTargets, config: FitConfig, first: bool,
         prior: torch.Tensor | None = None) -> FitResult:
    """Fit ``B`` rows at once with Adam.

    Args:
        init: ``(B, P)`` starting postures.
        targets: the rows' hulls (and silhouettes for objectives that need them).
        first: a start far from the answer (the first frame): a coarse stage at ``lr_first``
            up to ``max_iterations_first`` steps, then the tracking stage.
        prior: ``(B, P)`` each row's predicted posture, pulled towards with ``config.temporal`` in the tracking
            stage (None or ``temporal = 0``: no prior).

    Returns:
        :class:`FitResult` with each row's best posture.
    """
    config = config.resolved(body.name)
    if config.optimiser == "lm" and not body.linearises:
        raise TorchcapError(f"the {body.name} body cannot be fitted with optimiser = \"lm\" (its hull distances have "
                            "no linearisation); use \"adam\"")
    spec = get(config.objective)
    objective = spec.loss(body, targets, config)
    poses = body.clamp(init.to(torch.float64)).to(config.dtype)
    iterations = torch.zeros(poses.shape[0], dtype=torch.long)
    stages: list[tuple[FrameLoss, float | None, int | None]] = []  # (objective, lr, iteration cap)
    if first:
        # the coarse stage's objective (its own, or the one it names, with that one's segment weights unless
        # weights were given) with this fit's steps and stopping rule
        coarse_config = config if spec.coarse is None else replace(config, objective=spec.coarse).resolved(body.name)
        coarse = get(coarse_config.objective).loss(body, targets, coarse_config)
        coarse.surface.search_densely()
        stages.append((coarse, config.lr_first, config.max_iterations_first))
    stages.append((objective, config.lr, config.max_iterations))
    pull = None
    if prior is not None and config.temporal > 0:
        with torch.no_grad():
            pull = (body(prior.to(config.dtype)).ends, config.temporal * targets.counts.to(config.dtype))
    for k, (stage_objective, lr, cap) in enumerate(stages):
        tracking_stage = k == len(stages) - 1
        if tracking_stage and config.optimiser == "lm":
            poses, steps = lm_stage(body, stage_objective, poses, targets.counts > 0,
                                    min(int(cap or config.lm_iterations), config.lm_iterations), config, pull)
        else:
            poses, steps = _adam(body, stage_objective, poses, targets.counts > 0, lr, cap, config,
                                 pull if tracking_stage else None)
        iterations += steps
    with torch.no_grad():
        final_loss, D = objective.final(poses)
    return FitResult(poses.to(torch.float64), D.to(torch.float64), iterations, final_loss.to(torch.float64))


def _adam(body, objective, start, active, lr, cap, config, pull=None):
    """One Adam stage with per-row stopping; returns each row's best posture and its step count.

    A row stops once its objective has not fallen below ``(1 - rel_tol)`` times its best
    value for ``patience`` consecutive steps; stopped rows keep their best posture, and the
    objective is only evaluated for the rows still running (a batch costs the sum of its
    rows' steps, not its rows times the slowest row's). ``pull``: the temporal prior's end points ``(B, J, 3)``
    and weights ``(B,)`` (:func:`temporal_cost`), added to the objective minimised.
    """
    dt = config.dtype
    params = start.clone().requires_grad_(True)
    opt = torch.optim.Adam([params], lr=lr, eps=config.adam_eps)
    # (a constant step needs no scheduler: it would multiply the step by exactly 1 at every step)
    schedule = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=config.lr_decay) if config.lr_decay != 1 else None
    lower, upper = body.lower_limits.to(dt), body.upper_limits.to(dt)
    rows = params.shape[0]
    active = active.clone()
    best = torch.full((rows,), float("inf"), dtype=dt)
    best_params = start.clone()
    stall = torch.zeros(rows, dtype=torch.long)
    steps = torch.zeros(rows, dtype=torch.long)
    evaluated, running = None, objective
    for _ in range(cap):
        opt.zero_grad(set_to_none=True)
        idx = active.nonzero()[:, 0]
        if evaluated is None or not torch.equal(idx, evaluated):  # the running rows changed (they only ever stop)
            if len(idx) == rows:
                running = objective
            elif evaluated is None:
                running = objective.subset(idx)
            else:  # from the objective that ran last, so its per-centre state (the mesh's triangles) carries on
                running = running.subset(torch.searchsorted(evaluated, idx))
            evaluated = idx
        everyone = len(idx) == rows
        loss = running(params if everyone else params[idx])  # (R,)
        if pull is not None:
            loss = loss + temporal_cost(body, params if everyone else params[idx], pull[0][idx], pull[1][idx])
        if everyone:
            current = loss.detach()
        else:
            current = torch.full((rows,), float("inf"), dtype=dt)
            current[idx] = loss.detach()
        lower_than_best = active & (current < best)
        best_params = torch.where(lower_than_best[:, None], params.detach(), best_params)
        significant = current < best * (1 - config.rel_tol)
        best = torch.where(lower_than_best, current, best)
        stall = torch.where(significant, torch.zeros_like(stall), stall + 1)
        active &= stall < config.patience
        if not bool(active.any()):
            break
        (loss * (active if everyone else active[idx])).sum().backward()
        opt.step()
        if schedule is not None:
            schedule.step()
        with torch.no_grad():
            clamped = torch.maximum(torch.minimum(params, upper), lower)
            params.copy_(torch.where(active[:, None], clamped, best_params))
        steps += active
    return best_params, steps


def fit_candidates(body, starts: torch.Tensor, targets: FitTargets, config: FitConfig = FitConfig(),
                   first: bool = False, prior: torch.Tensor | None = None) -> FitResult:
    """Fit every row from ``K`` starts ``(K, B, P)`` in one batch and keep, per row, the lowest objective
    (``prior`` ``(B, P)``: each row's, for every start, as :func:`fit`).

    ``iterations`` counts the steps of all of a row's candidates (its cost).
    """
    k, b = starts.shape[:2]
    if k == 1:
        return fit(body, starts[0], targets, config, first=first, prior=prior)
    result = fit(body, starts.reshape(k * b, -1), repeat_targets(targets, k), config, first=first,
                 prior=None if prior is None else prior.repeat(k, 1))
    best = result.loss.reshape(k, b).argmin(0)  # (B,)
    rows = best * b + torch.arange(b)
    return FitResult(result.poses[rows], result.objective_D[rows], result.iterations.reshape(k, b).sum(0),
                     result.loss[rows])
