"""The multi-hypothesis tracker: the path decision against brute force, lost-limb evidence on hand-made cases,
merging and pruning with hysteresis, recovery of a lost arm, limb configurations, and what is kept on failure."""

import itertools

import pytest
import torch

from torchcap import SimpleDummy
from torchcap.bodies import make
from torchcap.bodies.simple.motions import motion
from torchcap.errors import TorchcapError
from torchcap.fitting import FitConfig, capture, make_targets
from torchcap.fitting import hypotheses as H
from torchcap.fitting.tracking import anchor_frame
from torchcap.metrics import part_errors
from torchcap.testing import rendered_walk


@pytest.fixture(scope="module")
def walk():
    return rendered_walk(4, (0.035,))


def _nodes(body, gen, frames, states):
    """Random lattice: ``frames`` nodes of up to ``states`` states near a walk posture."""
    base = motion("walk", body)[0]
    nodes = []
    for t in range(frames):
        n = int(torch.randint(1, states + 1, (1,), generator=gen))
        poses = body.clamp(base + 0.3 * torch.randn(n, base.shape[0], generator=gen, dtype=torch.float64))
        losses = torch.rand(n, generator=gen, dtype=torch.float64) * 1e-3 + 1e-4
        nodes.append(H.Node(t, [H.State(p, p, float(v), 0.0) for p, v in zip(poses, losses)]))
    return nodes


def test_best_path_is_the_brute_force_optimum():
    body = SimpleDummy()
    gen = torch.Generator().manual_seed(0)
    for case in range(60):
        nodes = _nodes(body, gen, frames=1 + case % 5, states=3)
        smoothness = [0.0, 0.3, 1.0, 10.0][case % 4]
        fast, slow = H.best_path(body, nodes, smoothness), H.best_path_reference(body, nodes, smoothness)

        def total(path, nodes=nodes, smoothness=smoothness):
            ends = [H._ends(body, torch.stack([s.pose for s in n.states])) for n in nodes]
            out = sum(n.states[k].loss for n, k in zip(nodes, path))
            for t in range(2, len(nodes)):
                a = ends[t][path[t]] - 2 * ends[t - 1][path[t - 1]] + ends[t - 2][path[t - 2]]
                out += smoothness * min(s.loss for s in nodes[t].states) * float((a**2).sum(-1).mean()) / 0.05**2
            return out

        assert abs(total(fast) - total(slow)) <= 1e-12 * max(1.0, total(slow)), case


def test_later_frames_decide_an_earlier_ambiguous_one():
    """Frame 0 prefers the wrong state by a little; the path through it must jump at frames 1-3, which the
    motion term forbids: the right state wins at frame 0 too. Without the motion term each frame's best wins."""
    body = SimpleDummy()
    right, wrong = motion("walk", body)[:4].clone(), motion("walk", body)[:4].clone()
    wrong[:, 12] -= 1.0  # the right upper arm swung forward
    nodes = [H.Node(0, [H.State(right[0], right[0], 1.01e-3, 0.0), H.State(wrong[0], wrong[0], 1.00e-3, 0.0)])]
    nodes += [H.Node(t, [H.State(right[t], right[t], 1.0e-3, 0.0), H.State(wrong[t], wrong[t], 1.3e-3, 0.0)])
              for t in (1, 2)]
    nodes += [H.Node(3, [H.State(right[3], right[3], 1.0e-3, 0.0)])]  # only the right folding is left
    assert H.best_path(body, nodes, 1.0) == [0, 0, 0, 0]
    assert H.best_path(body, nodes, 0.0) == [1, 0, 0, 0]


def test_voxel_size_of_a_lattice():
    g = torch.stack(torch.meshgrid(*[torch.arange(4, dtype=torch.float64)] * 3, indexing="ij"), -1).reshape(-1, 3)
    assert H.voxel_size(0.035 * g + torch.tensor([0.3, -1.2, 0.0175], dtype=torch.float64)) == pytest.approx(0.035)
    assert H.voxel_size(torch.zeros(1, 3, dtype=torch.float64)) == 0.0


def test_limb_evidence_flags_an_arm_outside_the_hull_only(walk):
    body, poses, rig, sil, hulls = walk
    targets = make_targets([hulls[0], hulls[0]])
    raised = poses[:1].clone()
    raised[0, 12] = -2.0  # the right upper arm raised forward, far outside the hull
    both = torch.cat([poses[:1], raised])
    config = FitConfig().resolved()
    outside, unexplained = H.limb_evidence(body, both, targets, config)
    names = [limb.name for limb in body.limbs]
    arm = names.index("right arm")
    assert float(outside[0].max()) < 0.1  # the true posture lies inside its hull
    assert float(outside[1, arm]) > 0.5 and float(torch.cat([outside[1, :arm], outside[1, arm + 1:]]).max()) < 0.1
    # the hull around the hanging arm is now unexplained, and it is nearest the right shoulder
    assert int(unexplained[1, arm]) > int(unexplained[0, arm]) + 10
    history = [H.deque([unexplained[0]]), H.deque([unexplained[0]])]
    hull_flags = H.lost_limbs(torch.zeros_like(outside), unexplained, history, targets.counts, 0.3)
    assert hull_flags[1, arm] and not hull_flags[0].any()
    assert H.lost_limbs(outside, unexplained, [H.deque(), H.deque()], targets.counts, 0.3)[1].tolist() == \
        [k == arm for k in range(len(names))]


def test_keep_merges_duplicates_and_prunes_with_hysteresis():
    body = SimpleDummy()
    base = motion("walk", body)[0]
    far = base.clone()
    far[0] += 0.5  # a posture half a metre away
    near = base.clone()
    near[0] += 0.005  # within MERGE_M of base
    config = FitConfig(margin=0.05, prune_frames=3, hypotheses=4)
    kept = H._keep(body, [H.State(near, near, 1.02, 0), H.State(base, base, 1.0, 0), H.State(far, far, 1.5, 0)],
                   config)
    assert [s.loss for s in kept] == [1.0, 1.5]  # the near duplicate merged into the better one
    behind = kept[1]
    for frame in range(2):  # behind for a second and third frame in a row: dropped at the third
        states = [H.State(base, base, 1.0, 0, kept[0].hypothesis), H.State(far, far, 1.5, 0, behind.hypothesis)]
        kept = H._keep(body, states, config)
        if frame == 0:
            assert len(kept) == 2 and kept[1].hypothesis.behind == 2
            behind = kept[1]
    assert len(kept) == 1
    # one frame within the margin resets the count
    h = H.Hypothesis(far, behind=2)
    kept = H._keep(body, [H.State(base, base, 1.0, 0), H.State(far, far, 1.01, 0, h)], config)
    assert len(kept) == 2 and kept[1].hypothesis.behind == 0
    capped = H._keep(body, [H.State(base + 0.1 * k, base, 1.0 + 0.001 * k, 0) for k in range(6)],
                     FitConfig(hypotheses=3))
    assert [s.loss for s in capped] == [1.0, 1.001, 1.002]


def test_a_lost_arm_is_recovered_and_counted(walk):
    """Seeded with the right arm raised far outside the hull, the paper's tracker keeps it there (no centre pulls
    it back); the multi-hypothesis tracker re-fits it and the row records the recovery."""
    body, poses, rig, sil, hulls = walk
    lost = poses[:1].clone()
    lost[0, 12] = -2.0
    frames = [make_targets([hulls[1]])]
    kw = dict(max_iterations=60)
    paper = capture(body, iter(frames), 0.0, FitConfig(tracking="paper", **kw), previous=lost)
    hyp = capture(body, iter(frames), 0.0, FitConfig(**kw), previous=lost)
    arm = [4, 6]  # the right upper arm and forearm
    assert float(part_errors(body, poses[1:2], paper.poses[0])[0, arm].max()) > 150
    assert float(part_errors(body, poses[1:2], hyp.poses[0])[0, arm].max()) < 40
    assert hyp.recoveries.tolist() == [[1]] and paper.recoveries.tolist() == [[0]]
    off = capture(body, iter(frames), 0.0, FitConfig(recovery="off", **kw), previous=lost)
    assert off.recoveries.tolist() == [[0]]
    assert float(part_errors(body, poses[1:2], off.poses[0])[0, arm].max()) > 150  # nothing else brings it back


def test_limbs_of_both_bodies_set_only_their_parameters():
    for name in ("simple", "mesh"):
        body = make(name)
        stand = body.standing_pose()[None]
        seen = set()
        for limb in body.limbs:
            out = limb.apply(stand)
            assert out.shape == (len(limb.configurations), 1, stand.shape[1])
            others = [i for i in range(stand.shape[1]) if i not in limb.parameters]
            assert torch.equal(out[:, 0, others], stand[:, others].expand(len(out), -1))
            assert torch.equal(body.clamp(out[:, 0]), out[:, 0])  # every configuration is within the limits
            assert not seen & set(limb.parameters)
            seen |= set(limb.parameters)
        assert {limb.name for limb in body.limbs} == {"right arm", "left arm", "right leg", "left leg"}


def test_a_failing_frame_keeps_what_was_fitted(walk):
    body, poses, rig, sil, hulls = walk
    got = []

    def frames():
        yield make_targets([hulls[0]])
        yield make_targets([hulls[1]])
        raise TorchcapError("frame 2: the carved hull is empty")

    with pytest.raises(TorchcapError, match="empty"):
        capture(body, frames(), 0.0, FitConfig(max_iterations=30, max_iterations_first=80),
                progress=lambda t, r, ms: got.append((t, r.poses.shape)))
    assert got == [(0, (1, 32)), (1, (1, 32))]


def test_window_decides_and_checkpoints_every_window_frames(walk):
    body, poses, rig, sil, hulls = walk
    events = []
    capture(body, iter([make_targets([h]) for h in hulls]), 0.0,
            FitConfig(max_iterations=20, max_iterations_first=60, window=2),
            progress=lambda t, r, ms: events.append(t), checkpoint=lambda: events.append("saved"))
    assert events == [0, 1, "saved", 2, 3, "saved"]


def test_anchor_frame_is_the_widest_hull():
    def targets(spread):
        pts = torch.tensor([[spread, 0, 1], [-spread, 0, 1], [0, 0, 0], [0, 0, 2]], dtype=torch.float64)[None]
        return torch.arange(1), make_targets.__globals__["FitTargets"](pts, torch.ones(1, 4, dtype=torch.bool))

    frames = [targets(s) for s in (0.2, 0.3, 0.6, 0.25)]
    assert anchor_frame(frames) == 2
    # a frame that does not hold every row is not a candidate
    assert anchor_frame(frames[:2] + [(torch.arange(0), frames[2][1])]) == 1


@pytest.mark.parametrize("bad, match", [({"tracking": "greedy"}, "tracking"), ({"direction": "up"}, "direction"),
                                        ({"recovery": "always"}, "recovery"), ({"margin": -1.0}, "margin"),
                                        ({"lost_fraction": 1.5}, "lost_fraction"), ({"hypotheses": 0}, "hypotheses"),
                                        ({"window": -1}, "window"), ({"smoothness": -0.1}, "smoothness")])
def test_bad_tracking_settings_are_named(bad, match):
    with pytest.raises(TorchcapError, match=match):
        FitConfig(**bad).validate()


def test_every_pair_of_limb_configurations_is_distinct():
    for name in ("simple", "mesh"):
        for limb in make(name).limbs:
            for a, b in itertools.combinations(limb.configurations, 2):
                assert float((a - b).abs().max()) > 0.2


@pytest.mark.parametrize("tracking", ["paper", "hypotheses"])
def test_a_subject_lost_for_many_frames_is_searched_afresh_when_seen_again(tracking):
    """Empty hulls over 1.2 m of the walk: the tracker keeps its last posture through them, then searches the
    next hull as a first frame, facing as it did (from the far posture it took 6 frames, and did not get below
    95 mm with the paper's tracking)."""
    from torchcap.cameras import RigBatch
    from torchcap.carving.carve import carve
    from torchcap.carving.grid import VoxelGrid

    body, poses, rig, sil, hulls = rendered_walk(42, (0.05,))
    empty = carve(torch.zeros_like(sil[:1]), RigBatch.stack([rig]), [VoxelGrid.from_bounds(voxel_size=0.05)])[0]
    assert empty.inner_voxels + empty.boundary_voxels == 0
    seq = [0, 1, 2] + list(range(3, 36, 3)) + [36, 37, 38]

    def targets():
        for f in seq:
            yield make_targets([empty if 3 <= f < 36 else hulls[f]])

    result = capture(body, targets(), 0.0, FitConfig(objective="paper", tracking=tracking))
    err = body.posture_error(poses[seq], result.poses[:, 0])
    assert float(err[:3].max()) < 25 and float(err[-3:].max()) < 30, err.tolist()
    assert torch.isfinite(result.poses).all()


@pytest.mark.parametrize("body_name", ["simple", "mesh"])
def test_temporal_cost_hand_checked_with_finite_gradients(body_name):
    from torchcap.fitting.optimiser import temporal_cost

    body = make(body_name)
    poses = body.motion("walk")[:3].to(torch.float64)
    ends = body(poses).ends
    weight = torch.tensor([2.0, 3.0, 0.5], dtype=torch.float64)
    assert torch.equal(temporal_cost(body, poses, ends, weight), torch.zeros(3, dtype=torch.float64))
    moved = poses.clone()
    moved[:, 0] += 0.01  # every end point 1 cm along x
    assert torch.allclose(temporal_cost(body, moved, ends, weight), weight * 1e-4, rtol=1e-9)
    wild = (torch.rand(5, poses.shape[1], generator=torch.Generator().manual_seed(0), dtype=torch.float64) - 0.5) * 6
    wild.requires_grad_(True)
    (grad,) = torch.autograd.grad(temporal_cost(body, wild, ends[:1].expand(5, -1, -1), torch.ones(5)).sum(), wild)
    assert torch.isfinite(grad).all()


def test_a_heavy_temporal_prior_holds_the_fit_at_the_prediction():
    """``fit`` with a prior: at a huge weight the result's end points stay at the prior's, off the hull's answer;
    without one it fits the hull."""
    from torchcap.fitting.optimiser import fit

    body, poses, rig, sil, hulls = rendered_walk(6, (0.05,))
    targets = make_targets([hulls[5]])
    prior = poses[5:6].clone()
    prior[:, 0] += 0.05  # 5 cm off the truth along x
    config = FitConfig(objective="paper", temporal=1e4)
    held = fit(body, poses[5:6], targets, config, prior=prior).poses
    free = fit(body, poses[5:6], targets, FitConfig(objective="paper")).poses
    assert abs(float(held[0, 0] - prior[0, 0])) < 0.01 and abs(float(held[0, 0] - poses[5, 0])) > 0.04
    assert abs(float(free[0, 0] - poses[5, 0])) < 0.02
