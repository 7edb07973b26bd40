"""Multi-hypothesis tracking: several postures per row, lost limbs re-fitted, a path chosen over the frames.

A hull can leave a limb's folding open (a forearm close to the trunk fits bent forwards or backwards), and a
tracker that keeps one posture per frame keeps the wrong folding until the limb swings clear. This tracker
keeps, per row, up to ``config.hypotheses`` postures as extra rows of one batch:

* **First frame**: the standing posture and the body's further starts (coarse stage), then every limb of the
  best of those in each of its alternative configurations (:attr:`torchcap.bodies.base.Body.limbs`); every fit
  within ``margin`` of the row's best is a hypothesis.
* **Tracking**: each hypothesis is fitted from its last posture (and, with ``predict``, from its
  constant-velocity prediction); hypotheses that converge to one posture merge (:data:`MERGE_M`).
* **Recovery**: a limb looks lost when part of its surface lies outside the hull (more than ``lost_fraction``
  of a segment's samples far from every boundary centre) or when the hull near it that no segment explains
  grows (:func:`lost_limbs`). It is re-fitted from each of its configurations with the rest of the posture
  kept; a re-fit within ``margin`` of the row's best becomes a hypothesis, and is tracked *backwards* over the
  undecided frames (up to :data:`BACKTRACK_FRAMES`), so a folding found late can explain the frames before.
* **Pruning**: a hypothesis whose objective stays more than ``margin`` above its row's best for
  ``prune_frames`` frames in a row is dropped (one noisy frame does not drop it); at most ``hypotheses`` stay.
* **Decision**: at the end of the sequence (or of every ``window`` frames) each row's path through the kept
  postures minimises the sum of the frames' objectives plus ``smoothness`` times the limbs' acceleration
  (:func:`best_path`, a second-order Viterbi pass), so frames where a limb is clear decide the frames where it is
  not.

Nothing here sees a true posture.
"""

from __future__ import annotations

import itertools
import time
from collections import deque
from dataclasses import dataclass, field, replace

import torch

from torchcap.fitting.config import FitConfig
from torchcap.fitting.optimiser import FitResult, fit
from torchcap.fitting.targets import FitTargets

MERGE_M = 0.02
"""Two postures whose segment axes' end points are all within this (m) are one hypothesis."""
SMOOTH_SCALE_M = 0.05
"""The motion term's scale: a mean end-point acceleration of this (m per frame squared) costs ``smoothness``
times the frame's best objective."""
LOST_DISTANCE_VOXELS = 1.5
"""A point further than this many voxels from the hull's boundary (or a boundary centre this far from the
body) is unexplained: a fitted surface lies within the boundary voxels (half a diagonal is 0.87 voxel)."""
UNEXPLAINED_GROWTH, UNEXPLAINED_FLOOR = 1.5, 0.01
"""A limb looks lost when the unexplained boundary centres within its reach exceed 1.5 times their fewest over
the hypothesis' last :data:`HISTORY_FRAMES` frames plus 1 % of the hull's centres (phantom volumes keep some
centres unexplained at every frame)."""
HISTORY_FRAMES = 5
RETRY_FRAMES = 3
"""After a re-fit of a limb that found nothing better, that limb of that hypothesis waits this many frames."""
PROBE_ITERATIONS = 30
"""Steps every alternative limb configuration is fitted before only the best of a limb's goes on."""
BACKTRACK_FRAMES = 16
"""A recovered hypothesis is tracked back over at most this many undecided frames (their targets are kept)."""

_lineages = itertools.count()


@dataclass
class Hypothesis:
    """One kept posture of a row and its bookkeeping; ``lineage`` names the chain of fits it continues."""

    pose: torch.Tensor  # (P,) its last fit
    before: torch.Tensor | None = None  # (P,) its fit the frame before (for the prediction)
    behind: int = 0  # consecutive frames more than ``margin`` above the row's best
    wait: dict = field(default_factory=dict)  # limb index -> frames until it may be re-fitted again
    history: deque = field(default_factory=lambda: deque(maxlen=HISTORY_FRAMES))  # per-limb unexplained counts
    lineage: int = field(default_factory=lambda: next(_lineages))
    recovered_at: int | None = None  # the frame at which its lineage re-fitted a lost limb


@dataclass
class State:
    """One fitted posture of one row at one frame: a node of the path :func:`best_path` chooses."""

    pose: torch.Tensor  # (P,)
    start: torch.Tensor  # (P,) where its fit started
    loss: float
    D: float
    hypothesis: Hypothesis | None = None  # what it continues (before :func:`_keep`) or is (after)
    recovered_at: int | None = None  # the frame at which its lineage re-fitted a lost limb
    evidence: torch.Tensor | None = None  # (L,) unexplained centres per limb (:func:`limb_evidence`)


@dataclass
class Node:
    """The states of one row at one frame, and what the frame cost the row (steps of all its fits)."""

    frame: int
    states: list[State]
    iterations: int = 0


# --- the decision ---------------------------------------------------------------------------------


def best_path(body, nodes: list[Node], smoothness: float) -> list[int]:
    """The state index at each node minimising the sum of objectives plus the motion term (a second-order
    Viterbi pass over pairs of consecutive states).

    The motion term at frame ``t >= 2`` is ``smoothness`` times the frame's best objective times the mean
    squared acceleration ``e[t] - 2 e[t-1] + e[t-2]`` of the segment axes' end points ``e`` over
    ``SMOOTH_SCALE_M ** 2``: a path that keeps the motion's pace is preferred to one that jumps to another
    folding and back, while a fast but steady limb pays nothing.
    """
    ends = [_ends(body, torch.stack([s.pose for s in n.states])) for n in nodes]
    losses = [torch.tensor([s.loss for s in n.states], dtype=torch.float64) for n in nodes]
    if len(nodes) == 1:
        return [int(losses[0].argmin())]
    cost = losses[0][:, None] + losses[1][None]  # (H0, H1): the pair (state at t-1, state at t)
    back = []
    for t in range(2, len(nodes)):
        accel = ends[t][None, None] - 2 * ends[t - 1][None, :, None] + ends[t - 2][:, None, None]  # (K, I, J, E, 3)
        motion = (accel**2).sum(-1).mean(-1)  # (K, I, J)
        total = cost[:, :, None] + smoothness * float(losses[t].min()) * motion / SMOOTH_SCALE_M**2
        best, arg = total.min(0)  # over the state at t-2: (I, J)
        cost = best + losses[t][None]
        back.append(arg)
    i, j = divmod(int(cost.argmin()), cost.shape[1])
    path = [j, i]
    for arg in reversed(back):
        path.append(int(arg[path[-1], path[-2]]))
    return path[::-1]


def best_path_reference(body, nodes: list[Node], smoothness: float) -> list[int]:
    """:func:`best_path` by trying every path (tests only: exponential)."""
    ends = [_ends(body, torch.stack([s.pose for s in n.states])) for n in nodes]
    best, arg = float("inf"), [0] * len(nodes)
    for path in itertools.product(*[range(len(n.states)) for n in nodes]):
        total = sum(n.states[k].loss for n, k in zip(nodes, path))
        for t in range(2, len(nodes)):
            accel = ends[t][path[t]] - 2 * ends[t - 1][path[t - 1]] + ends[t - 2][path[t - 2]]
            total += smoothness * min(s.loss for s in nodes[t].states) * float((accel**2).sum(-1).mean()) \
                / SMOOTH_SCALE_M**2
        if total < best:
            best, arg = total, list(path)
    return arg


def _ends(body, poses: torch.Tensor) -> torch.Tensor:
    """``(H, 2J, 3)`` the segment axes' end points of ``(H, P)`` postures."""
    sk = body(poses.to(torch.float64))
    return torch.cat([sk.starts, sk.ends], 1)


# --- detecting a lost limb ------------------------------------------------------------------------


def voxel_size(centres: torch.Tensor) -> float:
    """The lattice spacing (m) of ``(N, 3)`` voxel centres: the smallest step between distinct coordinates."""
    steps = []
    for axis in range(3):
        values = torch.unique(torch.round(centres[:, axis] * 1e6)) / 1e6
        if len(values) > 1:
            steps.append(float(values.diff().min()))
    return min(steps) if steps else 0.0


def limb_evidence(body, poses: torch.Tensor, targets: FitTargets, config: FitConfig, samples: int = 24,
                  hull: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """What tells that a limb is lost, for ``(B, P)`` postures, one per row of ``targets``.

    Returns:
        outside: ``(B, L)`` the largest fraction, over the limb's segments, of a segment's surface samples
            further than ``LOST_DISTANCE_VOXELS`` voxels from every boundary centre (outside the hull).
        unexplained: ``(B, L)`` boundary centres further than that from the body's surface whose nearest limb
            root (its first segment's start) is this limb's and within the limb's length of it (0 unless
            ``hull``).
    """
    from torchcap.fitting.objectives import get

    limbs = body.limbs
    b = poses.shape[0]
    outside = torch.zeros(b, len(limbs), dtype=torch.float64)
    unexplained = torch.zeros(b, len(limbs), dtype=torch.long)
    if not limbs or b == 0:
        return outside, unexplained
    sk = body(poses.to(torch.float64))
    local = body.surface_samples(samples).to(torch.float64)  # (J, M, 3)
    world = torch.einsum("bjck,jmk->bjmc", sk.frames, local) + sk.starts[:, :, None]  # (B, J, M, 3)
    if hull:
        with torch.no_grad():
            closest = get("paper").loss(body, targets, config).surface.closest(body(poses.to(config.dtype)), exact=True)
        distance = closest.sq_distance.to(torch.float64).sqrt()  # (P,) flat over the rows
    row_of = targets.valid.nonzero()[:, 0]
    roots = torch.stack([sk.starts[:, limb.segments[0]] for limb in limbs], 1)  # (B, L, 3)
    reach = torch.stack([body.lengths[list(limb.segments)].sum() for limb in limbs]).to(torch.float64)  # (L,)
    for r in range(b):
        centres = targets.points[r][targets.valid[r]].to(torch.float64)
        if len(centres) < 2:
            continue
        tau = LOST_DISTANCE_VOXELS * voxel_size(centres)
        near = torch.cdist(world[r].reshape(-1, 3), centres).min(-1).values.reshape(world.shape[1:3])  # (J, M)
        far = (near > tau).double().mean(-1)  # (J,)
        for k, limb in enumerate(limbs):
            outside[r, k] = far[list(limb.segments)].max()
        lost = centres[distance[row_of == r] > tau] if hull else centres[:0]
        if len(lost):
            d = torch.cdist(lost, roots[r])  # (U, L)
            nearest = d.argmin(-1)
            within = d.gather(1, nearest[:, None])[:, 0] <= reach[nearest]
            unexplained[r] = torch.bincount(nearest[within], minlength=len(limbs))
    return outside, unexplained


def lost_limbs(outside: torch.Tensor, unexplained: torch.Tensor, history: list[deque], counts: torch.Tensor,
               lost_fraction: float) -> torch.Tensor:
    """``(B, L)`` booleans from :func:`limb_evidence`: a segment's surface outside the hull (``outside`` above
    ``lost_fraction``), or unexplained centres near the limb grown past :data:`UNEXPLAINED_GROWTH` times
    their fewest in ``history`` (each row's last per-limb counts ``(L,)``) plus :data:`UNEXPLAINED_FLOOR`
    times the row's ``counts`` of centres."""
    out = outside > lost_fraction
    for r, past in enumerate(history):
        if past:
            fewest = torch.stack(list(past)).min(0).values.to(torch.float64)
            out[r] |= unexplained[r] > UNEXPLAINED_GROWTH * fewest + UNEXPLAINED_FLOOR * float(counts[r])
    return out


# --- the fits of one frame ------------------------------------------------------------------------


def _fit_states(body, starts: list[torch.Tensor], rows: list[int], targets: FitTargets, config: FitConfig,
                first: bool = False, priors: list[torch.Tensor] | None = None) -> tuple[list[State], list[int]]:
    """Fit ``starts`` (one ``(P,)`` each) against the targets' rows ``rows`` in one batch: a state and its
    step count per start (``priors``: each start's temporal prior posture, :attr:`FitConfig.temporal`)."""
    init = torch.stack(starts)
    result = fit(body, init, targets.select(torch.tensor(rows, dtype=torch.long)), config, first=first,
                 prior=None if priors is None else torch.stack(priors))
    states = [State(result.poses[i], init[i], float(result.loss[i]), float(result.objective_D[i]))
              for i in range(len(init))]
    return states, result.iterations.tolist()


def _probe(body, starts: list[torch.Tensor], rows: list[int], groups: list, targets: FitTargets,
           config: FitConfig) -> tuple[dict, dict]:
    """Fit many alternative starts cheaply: each for :data:`PROBE_ITERATIONS` steps, then only the best of each
    group (``groups``: one hashable key per start) on to convergence. Returns ``{group: state}`` and
    ``{group: steps of all its fits}``."""
    probed, steps = _fit_states(body, starts, rows, targets, replace(config, max_iterations=PROBE_ITERATIONS))
    best: dict = {}
    spent: dict = {}
    for i, (g, s, n) in enumerate(zip(groups, probed, steps)):
        spent[g] = spent.get(g, 0) + n
        if g not in best or s.loss < probed[best[g]].loss:
            best[g] = i
    keys = list(best)
    finished, more = _fit_states(body, [probed[best[g]].pose for g in keys], [rows[best[g]] for g in keys], targets,
                                 config)
    for g, s, n in zip(keys, finished, more):
        s.start = starts[best[g]]
        spent[g] += n
    return dict(zip(keys, finished)), spent


def _first_frame(body, starts: torch.Tensor, targets: FitTargets, config: FitConfig,
                 local: list[int]) -> dict[int, tuple[list[State], int]]:
    """Every first-frame fit of the targets' rows ``local``: from the starts ``(K, R, P)`` (coarse stage), then
    each limb in each configuration from the best of those (:func:`_probe`); the fits within ``margin`` of the
    best are the row's hypotheses. Index -> (states, steps)."""
    k, n = starts.shape[0], len(local)
    states, steps = _fit_states(body, [starts[i, j] for i in range(k) for j in range(n)], local * k, targets,
                                config, first=True)
    out = {r: ([states[i * n + j] for i in range(k)], sum(steps[i * n + j] for i in range(k)))
           for j, r in enumerate(local)}
    best = torch.stack([min(out[r][0], key=lambda s: s.loss).pose for r in local])  # (R, P)
    starts_, rows, groups = [], [], []
    for k, limb in enumerate(body.limbs):
        for a in limb.apply(best):
            for j, r in enumerate(local):
                starts_.append(body.clamp(a[j]))
                rows.append(r)
                groups.append((r, k))
    if starts_:
        found, spent = _probe(body, starts_, rows, groups, targets, config)
        for (r, _), state in found.items():
            out[r] = (out[r][0] + [state], out[r][1])
        for (r, _), n in spent.items():
            out[r] = (out[r][0], out[r][1] + n)
    for r in local:
        best_loss = min(s.loss for s in out[r][0])
        out[r] = ([s for s in out[r][0] if s.loss <= best_loss * (1 + config.margin)], out[r][1])
    return out


def _track_frame(body, hyps: dict[int, list[Hypothesis]], targets: FitTargets, config: FitConfig,
                 local: dict[int, int]) -> dict[int, tuple[list[State], int]]:
    """Fit every hypothesis of the rows ``local`` (row -> index into ``targets``) from its last posture and,
    with ``predict``, its prediction (both fits are states: :func:`_keep` merges them where they agree).
    Row -> (states, steps)."""
    starts, rows, owners, priors = [], [], [], []
    for r, i in local.items():
        for h in hyps[r]:
            predicted = h.pose if h.before is None else body.clamp(2 * h.pose - h.before)
            candidates = [h.pose]
            if config.predict and h.before is not None:
                candidates.append(predicted)
            for c in candidates:
                starts.append(c)
                rows.append(i)
                owners.append((r, h))
                priors.append(predicted)  # the temporal prior (FitConfig.temporal) pulls towards the hypothesis' pace
    fitted, steps = _fit_states(body, starts, rows, targets, config, priors=priors if config.temporal > 0 else None)
    out: dict[int, tuple[list[State], int]] = {r: ([], 0) for r in local}
    for s, (r, h), n in zip(fitted, owners, steps):  # both fits stay: the prediction may find another folding
        s.hypothesis, s.recovered_at = h, h.recovered_at
        out[r] = (out[r][0] + [s], out[r][1] + n)
    return out


def _recover(body, found: dict[int, tuple[list[State], int]], targets: FitTargets, config: FitConfig,
             local: dict[int, int], frame: int) -> list[tuple[int, State]]:
    """Re-fit the lost limbs of every state in ``found`` from each of the limb's configurations, the rest of
    the posture kept (only the best configuration of each limb is fitted to the end, :func:`_probe`); a re-fit
    within ``margin`` of its row's best joins the row's states, a new lineage, and the re-fitted limb of the
    state it came from waits :data:`RETRY_FRAMES`. Updates ``found`` in place; returns the (row, state) re-fits
    that joined."""
    limbs = body.limbs
    if not limbs or not found:
        return []
    order = [(r, s) for r in found for s in found[r][0]]
    picked = targets.select(torch.tensor([local[r] for r, _ in order]))
    outside, unexplained = limb_evidence(body, torch.stack([s.pose for _, s in order]), picked, config,
                                         hull=config.recovery == "hull")
    histories = [s.hypothesis.history if s.hypothesis is not None else deque() for _, s in order]
    lost = lost_limbs(outside, unexplained, histories if config.recovery == "hull" else [deque()] * len(order),
                      picked.counts, config.lost_fraction)
    for (_, s), counts in zip(order, unexplained):
        s.evidence = counts  # becomes the kept hypothesis' history
    starts, rows, owners = [], [], []
    for (r, s), flags in zip(order, lost):
        for k in flags.nonzero()[:, 0].tolist():
            if s.hypothesis is not None and s.hypothesis.wait.get(k, 0) > 0:
                continue
            for a in limbs[k].apply(s.pose[None])[:, 0]:
                starts.append(body.clamp(a))
                rows.append(local[r])
                owners.append((r, s, k))
    if not starts:
        return []
    found_, spent = _probe(body, starts, rows, [(id(s), k, r) for r, s, k in owners], targets, config)
    owner_of = {(id(s), k, r): (s, k) for r, s, k in owners}
    best: dict = {}
    for key, refit in found_.items():
        s, k = owner_of[key]
        r = key[2]
        found[r] = (found[r][0], found[r][1] + spent[key])
        best[key] = (refit, k, s, r)
    joined = []
    row_best = {r: min(s.loss for s in found[r][0]) for r in found}
    for refit, k, s, r in best.values():
        if refit.loss < row_best[r] * (1 + config.margin):
            refit.hypothesis = Hypothesis(s.hypothesis.pose if s.hypothesis is not None else s.pose)
            refit.recovered_at = frame
            found[r][0].append(refit)
            joined.append((r, refit))
        if s.hypothesis is not None:  # re-fitted: found nothing, or the re-fit now goes on as its own hypothesis
            s.hypothesis.wait[k] = RETRY_FRAMES
    return joined


def _keep(body, states: list[State], config: FitConfig) -> list[State]:
    """The states a row keeps: duplicates merged (the lower objective stays), those more than ``margin`` above
    the best for ``prune_frames`` frames dropped, at most ``hypotheses`` (lowest objectives first). Each kept
    state's ``hypothesis`` becomes the hypothesis it goes on as."""
    states = sorted(states, key=lambda s: s.loss)
    ends = _ends(body, torch.stack([s.pose for s in states]))
    kept: list[int] = []
    for i in range(len(states)):
        if all(float((ends[i] - ends[j]).norm(dim=-1).max()) > MERGE_M for j in kept):
            kept.append(i)
    best = states[0].loss
    out = []
    for i in kept:
        s = states[i]
        h = s.hypothesis
        behind = (h.behind if h is not None else 0) + 1 if s.loss > best * (1 + config.margin) else 0
        if behind >= config.prune_frames:
            continue
        nxt = Hypothesis(s.pose, None if h is None else h.pose, behind,
                         {} if h is None else {k: n - 1 for k, n in h.wait.items() if n > 1},
                         deque(h.history, maxlen=HISTORY_FRAMES) if h is not None else deque(maxlen=HISTORY_FRAMES),
                         h.lineage if h is not None else next(_lineages), s.recovered_at)
        if s.evidence is not None:
            nxt.history.append(s.evidence)
        s.hypothesis = nxt
        out.append(s)
        if len(out) == config.hypotheses:
            break
    return out


def _backtrack(body, joined: list[tuple[int, State]], nodes: dict[int, list[Node]], kept_targets: deque,
               config: FitConfig) -> None:
    """Track each recovered state back over its row's undecided frames whose targets are kept, adding a state
    to each earlier node until it meets a posture already there (within :data:`MERGE_M`) or falls more than
    ``margin`` behind that node's best for ``prune_frames`` frames."""
    live = [(r, s.pose, s.hypothesis.lineage if s.hypothesis else next(_lineages), s.recovered_at, 0)
            for r, s in joined]
    for back, (frame, index, targets) in enumerate(reversed(list(kept_targets)[:-1]), start=1):
        starts, rows, owners = [], [], []
        for r, pose, lineage, at, behind in live:
            row_nodes = nodes.get(r, [])
            if len(row_nodes) <= back or row_nodes[-1 - back].frame != frame or r not in index:
                continue
            starts.append(pose)
            rows.append(index[r])
            owners.append((r, lineage, at, behind, row_nodes[-1 - back]))
        if not starts:
            return
        fitted, steps = _fit_states(body, starts, rows, targets, config)
        live = []
        for s, (r, lineage, at, behind, node), n in zip(fitted, owners, steps):
            node.iterations += n
            there = _ends(body, torch.stack([x.pose for x in node.states]))
            if float((there - _ends(body, s.pose[None])).norm(dim=-1).amax(-1).min()) <= MERGE_M:
                continue  # it met a posture already there: from here on it is that one
            best = min(x.loss for x in node.states)
            behind = behind + 1 if s.loss > best * (1 + config.margin) else 0
            if behind >= config.prune_frames:
                continue
            s.hypothesis, s.recovered_at = Hypothesis(s.pose, lineage=lineage), at
            node.states.append(s)
            live.append((r, s.pose, lineage, at, behind))


# --- the tracker ----------------------------------------------------------------------------------


@dataclass
class Tracked:
    """What :func:`track` returns, one tensor per frame over the ``B`` rows (rows a frame lacks: NaN, 0)."""

    poses: list[torch.Tensor] = field(default_factory=list)
    starts: list[torch.Tensor] = field(default_factory=list)
    D: list[torch.Tensor] = field(default_factory=list)
    iterations: list[torch.Tensor] = field(default_factory=list)
    recoveries: list[torch.Tensor] = field(default_factory=list)
    hypotheses: list[torch.Tensor] = field(default_factory=list)
    fit_ms: list[float] = field(default_factory=list)


def track(body, frames, initial, config: FitConfig, size: int, progress=None, seeds=None, checkpoint=None) -> Tracked:
    """Track ``frames`` (``(rows, targets)`` per frame, rows as in :func:`torchcap.fitting.tracking.capture`).

    Args:
        initial: callable ``(targets, rows, facing=None) -> (K, R, P)``, the first-frame starts of rows without
            a hypothesis (``facing``: ``{row: heading}``, radians, in place of the capture's heading). A row whose
            hull was empty at its last frame is searched afresh, as a first frame, at its next frame with a hull,
            facing as it did.
        config: a resolved :class:`FitConfig`.
        size: the number of rows ``B``.
        seeds: ``{row: Hypothesis}`` to go on from (an interrupted capture); other rows start at their first frame.
        progress: called ``(frame, FitResult of the frame's rows, ms)`` for each frame once it is decided.
        checkpoint: called ``()`` after each decision: each row then goes on from its last two decided postures
            only, so a capture continued from those (``seeds``) is the same as one not interrupted.
    """
    hyps: dict[int, list[Hypothesis]] = {r: [h] for r, h in (seeds or {}).items()}
    lost: dict[int, float] = {}  # rows whose last frame had an empty hull -> the heading they had then
    nodes: dict[int, list[Node]] = {}
    frame_rows: list[torch.Tensor] = []
    kept_targets: deque = deque(maxlen=BACKTRACK_FRAMES + 1)  # (frame, row -> index, targets) of undecided frames
    out = Tracked()
    try:
        for t, (rows, targets) in enumerate(frames):
            t0 = time.perf_counter()
            ids = rows.tolist()
            local = {r: i for i, r in enumerate(ids)}
            kept_targets.append((t, local, targets))
            found: dict[int, tuple[list[State], int]] = {}
            counts = targets.counts.tolist()
            again = [r for r in ids if r in lost and r in hyps and counts[local[r]] > 0]  # a hull again: search
            for r in again:
                del hyps[r]
            fresh = [r for r in ids if r not in hyps]
            if fresh:  # rows found again face as they did when lost
                starts = initial(targets.select(torch.tensor([local[r] for r in fresh])), fresh,
                                 {r: lost[r] for r in again})
                for i, value in _first_frame(body, starts, targets, config, [local[r] for r in fresh]).items():
                    found[ids[i]] = value
            tracked = {r: local[r] for r in ids if r in hyps}
            joined: list[tuple[int, State]] = []
            if tracked:
                new = _track_frame(body, hyps, targets, config, tracked)
                if config.recovery != "off":
                    joined = _recover(body, new, targets, config, tracked, t)
                found.update(new)
            for r in ids:
                states, steps = found[r]
                kept = _keep(body, states, config)
                hyps[r] = [s.hypothesis for s in kept if s.hypothesis is not None]  # _keep gave each one
                nodes.setdefault(r, []).append(Node(t, kept, steps))
                if counts[local[r]] == 0:
                    lost[r] = float(body.heading(kept[0].pose[None])[0])
                else:
                    lost.pop(r, None)
            joined = [(r, s) for r, s in joined if any(s is k for k in nodes[r][-1].states)]
            if joined:
                _backtrack(body, joined, nodes, kept_targets, config)
            out.fit_ms.append(1000 * (time.perf_counter() - t0))
            frame_rows.append(rows)
            if config.window and len(frame_rows) - len(out.poses) == config.window:
                _decide(body, nodes, hyps, frame_rows, out, size, config, progress)
                kept_targets.clear()
                if checkpoint is not None:
                    checkpoint()
    finally:  # what is fitted is decided and reported, also when a later frame fails
        if len(frame_rows) > len(out.poses):
            _decide(body, nodes, hyps, frame_rows, out, size, config, progress)
            if checkpoint is not None:
                checkpoint()
    return out


def _decide(body, nodes: dict[int, list[Node]], hyps: dict[int, list[Hypothesis]], frame_rows: list[torch.Tensor],
            out: Tracked, size: int, config: FitConfig, progress) -> None:
    """Choose each row's path over its undecided frames, append those frames to ``out`` and report them; each
    row goes on from its chosen posture only. A row's recovery counts at the frame its lineage re-fitted the
    limb, once the path uses that lineage."""
    first = len(out.poses)
    chosen: dict[tuple[int, int], State] = {}
    cost: dict[tuple[int, int], tuple[int, int]] = {}
    recovered: set[tuple[int, int]] = set()
    for r, row_nodes in nodes.items():
        if not row_nodes:
            continue
        path = best_path(body, row_nodes, config.smoothness)
        for node, k in zip(row_nodes, path):
            s = node.states[k]
            chosen[(node.frame, r)] = s
            cost[(node.frame, r)] = (node.iterations, len(node.states))
            if s.recovered_at is not None and s.recovered_at >= row_nodes[0].frame:
                recovered.add((s.recovered_at, r))
        last = row_nodes[-1].states[path[-1]]
        before: torch.Tensor | None = None
        if len(path) > 1:
            before = row_nodes[-2].states[path[-2]].pose
        else:
            before = last.hypothesis.before if last.hypothesis is not None else None
        hyps[r] = [Hypothesis(last.pose, before)]  # what a resumed capture has: the last two postures
        nodes[r] = []
    p = next(iter(chosen.values())).pose.shape[0]
    for t in range(first, len(frame_rows)):
        rows = frame_rows[t]
        poses = torch.full((size, p), float("nan"), dtype=torch.float64)
        starts, D, loss = poses.clone(), torch.full((size,), float("nan"), dtype=torch.float64), None
        loss = D.clone()
        its, recs, count = (torch.zeros(size, dtype=torch.long) for _ in range(3))
        for r in rows.tolist():
            s = chosen[(t, r)]
            poses[r], starts[r], D[r], loss[r] = s.pose, s.start, s.D, s.loss
            its[r], count[r] = cost[(t, r)]
            recs[r] = int((t, r) in recovered)
        for name, value in (("poses", poses), ("starts", starts), ("D", D), ("iterations", its),
                            ("recoveries", recs), ("hypotheses", count)):
            getattr(out, name).append(value)
        if progress is not None:
            progress(t, FitResult(poses[rows], D[rows], its[rows], loss[rows], recs[rows], count[rows]), out.fit_ms[t])
