"""Real-world conditions: each transform against a slow, obvious reference; seeds; the config's checks."""

import math

import numpy as np
import pytest
import torch

from torchcap.conditions import IDEAL, Condition, apply, generator, parse_conditions, render
from torchcap.conditions import masks as m
from torchcap.conditions.calibration import perturb_rig
from torchcap.conditions.shadow import feet, floor_points, shadow_masks
from torchcap.conditions.timing import interpolate, render_offset
from torchcap.errors import TorchcapError
from torchcap.report.conditions import crossing, curves


def random_masks(seed: int, shape=(3, 2, 23, 31)) -> torch.Tensor:
    """Blobby random masks: thresholded smoothed noise (outlines with corners, holes and thin parts)."""
    g = torch.Generator().manual_seed(seed)
    noise = torch.rand(shape, generator=g)
    smooth = torch.nn.functional.avg_pool2d(noise.reshape(-1, 1, *shape[-2:]), 5, 1, 2).reshape(shape)
    return smooth > smooth.median()


def nearest(masks: np.ndarray) -> np.ndarray:
    """``(H, W)``: each pixel's distance to the nearest set pixel of one mask (brute force; inf if none)."""
    ys, xs = np.nonzero(masks)
    h, w = masks.shape
    yy, xx = np.mgrid[:h, :w]
    if len(ys) == 0:
        return np.full((h, w), np.inf)
    d = np.sqrt((yy[..., None] - ys) ** 2 + (xx[..., None] - xs) ** 2)
    return d.min(-1)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("radius", [0.5, 1.0, 1.5, 2.3, 4.0])
def test_within_and_erode_against_distances(seed, radius):
    masks = random_masks(seed)
    got = m.within(masks, radius)
    eroded = m.erode(masks, radius)
    for index in np.ndindex(*masks.shape[:2]):
        mask = masks[index].numpy()
        expect = nearest(mask) <= radius + 1e-9
        np.testing.assert_array_equal(got[index].numpy(), expect)
        # a pixel stays iff no background pixel, the border's outside included, is within the radius
        padded = np.pad(~mask, 6, constant_values=True)
        keep = (nearest(padded) > radius + 1e-9)[6:-6, 6:-6]
        np.testing.assert_array_equal(eroded[index].numpy(), keep)
    np.testing.assert_array_equal(m.erode(masks, -radius).numpy(), got.numpy())


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("radius", [0.5, 1.0, 1.5, 2.3])
def test_majority_against_counted_votes(seed, radius):
    masks = random_masks(seed)
    a = masks.numpy()
    h, w = a.shape[-2:]
    k = int(math.floor(radius))
    disc = [(dy, dx) for dy in range(-k, k + 1) for dx in range(-k, k + 1) if dy * dy + dx * dx <= radius * radius]
    expected = a.copy()
    if radius >= 1:
        for index in np.ndindex(*a.shape[:-2], h, w):
            *lead, y, x = index
            votes = sum(bool(a[(*lead, y + dy, x + dx)]) for dy, dx in disc if 0 <= y + dy < h and 0 <= x + dx < w)
            expected[index] = 2 * votes > len(disc)
    assert np.array_equal(m.majority(masks, radius).numpy(), expected)


def test_majority_removes_specks_fills_pinholes_and_keeps_straight_edges():
    masks = torch.zeros(1, 12, 12, dtype=torch.bool)
    masks[0, :, 6:] = True  # a straight edge
    masks[0, 2, 2] = True  # a speck
    masks[0, 8, 9] = False  # a pinhole
    clean = m.majority(masks, 1.5)
    assert not clean[0, 2, 2] and clean[0, 8, 9]
    assert torch.equal(clean[0, 1:-1, 1:-1], (torch.arange(12) >= 6).expand(12, 12)[1:-1, 1:-1])


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("band", [0.5, 1.0, 2.0, 3.5])
def test_jitter_flips_half_the_band_and_nothing_else(seed, band):
    masks = random_masks(seed, (4, 3, 40, 50))
    in_band = m.boundary_band(masks, band)
    for index in np.ndindex(*masks.shape[:2]):
        mask = masks[index].numpy()
        other = nearest(~mask) * mask + nearest(mask) * ~mask  # distance to the other label
        np.testing.assert_array_equal(in_band[index].numpy(), other <= band + 0.5 + 1e-9)
    out = m.jitter(masks, band, torch.Generator().manual_seed(seed))
    changed = out ^ masks
    assert not (changed & ~in_band).any()
    n = int(in_band.sum())
    assert abs(int(changed.sum()) - n / 2) < 4 * math.sqrt(n / 4)  # binomial(n, 1/2) within 4 sigma
    again = m.jitter(masks, band, torch.Generator().manual_seed(seed))
    assert torch.equal(out, again)
    assert torch.equal(m.jitter(masks, 0.0, torch.Generator()), masks)


@pytest.mark.parametrize("fraction", [0.05, 0.2, 0.5])
def test_holes_remove_at_least_the_fraction_and_only_silhouette(fraction):
    masks = torch.zeros(2, 2, 60, 60, dtype=torch.bool)
    masks[..., 10:50, 20:40] = True
    out = m.holes(masks, fraction, torch.Generator().manual_seed(3))
    assert not (out & ~masks).any()
    removed = 1 - out.sum((-2, -1)).double() / masks.sum((-2, -1)).double()
    assert (removed >= fraction).all() and (removed < fraction + 0.15).all(), removed
    assert not torch.equal(out[0, 0], out[0, 1])  # each mask its own blobs


def test_missing_masks_at_the_rate_asked():
    g = torch.Generator().manual_seed(0)
    miss = m.missing(2000, 5, 0.1, g)
    assert miss.shape == (2000, 5) and abs(miss.double().mean() - 0.1) < 0.01
    assert not m.missing(10, 5, 0.0, g).any()


def test_calibration_errors_have_the_magnitudes_asked():
    from torchcap.cameras.presets import preset
    from torchcap.rotations import matrix_to_rodrigues

    rig = preset("P1")
    big = rig[[0] * 500 + [1] * 500 + [2] * 500]
    wrong = perturb_rig(big, 0.5, 10.0, 1.0, torch.Generator().manual_seed(1))
    angle = matrix_to_rodrigues(wrong.R @ big.R.transpose(1, 2)).norm(dim=1)
    assert abs(math.degrees(float(angle.pow(2).mean().sqrt())) - 0.5) < 0.03
    shift = (wrong.centres - big.centres).norm(dim=1) * 1000
    assert abs(float(shift.pow(2).mean().sqrt()) - 10.0) < 0.6
    scale = wrong.K[:, 0, 0] / big.K[:, 0, 0] - 1
    assert abs(float(scale.std()) * 100 - 1.0) < 0.07
    assert torch.allclose(wrong.K[:, 1, 1] / big.K[:, 1, 1] - 1, scale)
    assert torch.equal(wrong.K[:, :2, 2], big.K[:, :2, 2]) and torch.equal(wrong.sizes, big.sizes)
    same = perturb_rig(rig, 0.0, 0.0, 0.0, torch.Generator())
    for name in ("K", "R", "t"):
        assert torch.allclose(getattr(same, name), getattr(rig, name), atol=1e-12)


def test_interpolation_between_frames():
    poses = torch.arange(12, dtype=torch.float64).reshape(4, 3) ** 2
    out = interpolate(poses, torch.tensor([0.0, 1.0, 1.5, 2.25, -0.4, 3.7]))
    expect = torch.stack([poses[0], poses[1], (poses[1] + poses[2]) / 2, 0.75 * poses[2] + 0.25 * poses[3],
                          poses[0], poses[3]])
    assert torch.allclose(out, expect)


@pytest.fixture(scope="module")
def studio():
    from torchcap.bodies import make
    from torchcap.cameras.presets import preset

    body = make("simple")
    return body, body.motion("walk"), preset("P1+top", size=(160, 120))


def test_cameras_out_of_sync_see_between_frames(studio):
    body, motion, rig = studio
    frames = [3, 4, 5]
    same = render_offset(body, motion, frames, [rig] * 3, torch.zeros(len(rig), dtype=torch.float64))
    assert torch.equal(same, body.render(motion[frames], rig))
    shift = torch.tensor([1.0, 0.0, -1.0, 0.5, 0.0], dtype=torch.float64)
    late = render_offset(body, motion, frames, [rig] * 3, shift)
    assert torch.equal(late[:, 0], body.render(motion[[4, 5, 6]], rig[0])[:, 0])
    assert torch.equal(late[:, 2], body.render(motion[[2, 3, 4]], rig[2])[:, 0])
    half = body.render((motion[[3, 4, 5]] + motion[[4, 5, 6]]) / 2, rig[3])[:, 0]
    assert torch.equal(late[:, 3], half)


def test_floor_points_of_a_camera_looking_down():
    from torchcap.cameras.rig import make_rig

    rig = make_rig(["down"], [[0.5, -0.2, 4.0]], [[0.5, -0.2, 0.0]], [[0.0, 1.0, 0.0]], [400.0], size=(81, 61))
    hit, inside = floor_points(rig, 61, 81)
    assert inside.all()
    # the principal point (40, 30) sees the floor straight below; a pixel 40 px right lies 0.4 m along camera x
    assert torch.allclose(hit[0, 30, 40], torch.tensor([0.5, -0.2], dtype=torch.float64), atol=1e-12)
    x_axis = rig.R[0, 0]  # camera x in world coordinates
    expect = torch.tensor([0.5, -0.2], dtype=torch.float64) + 0.4 * x_axis[:2].to(torch.float64)
    assert torch.allclose(hit[0, 30, 80], expect, atol=1e-12)


def test_shadow_is_joined_to_the_feet(studio):
    body, motion, rig = studio
    frames = [0, 10]
    shadow = shadow_masks(body, motion[frames], [rig] * 2, 1.0, 120, 160)
    sil = body.render(motion[frames], rig)
    assert (shadow.sum((-2, -1)) > 0).all()
    at = feet(body, motion[frames])
    assert (at - motion[frames, None, :2]).norm(dim=-1).max() < 0.6  # the feet: below the root, a stride apart
    assert (at[:, 0] - at[:, 1]).norm(dim=-1).min() > 0.05  # two feet, not one twice
    joined = m.within(sil, 1.5) & shadow
    assert (joined.sum((-2, -1)) > 0).all()  # every camera sees the shadow touch the silhouette
    longer = shadow_masks(body, motion[frames], [rig] * 2, 2.0, 120, 160)
    assert (longer.sum() > shadow.sum()) and not (shadow & ~longer).any()


def test_apply_ideal_changes_nothing_and_seeds_repeat(studio):
    body, motion, rig = studio
    masks = body.render(motion[:2], rig)
    out = apply(masks, [rig, rig], IDEAL)
    assert torch.equal(out.masks, masks) and out.rigs[0] is rig and not out.missing.any()
    cond = Condition(mask_jitter_px=1.0, holes=0.05, drop=0.3, calib_rot_deg=0.2, calib_pos_mm=5, seed=4)
    a, b = apply(masks, [rig, rig], cond, "P1+top", "walk"), apply(masks, [rig, rig], cond, "P1+top", "walk")
    assert torch.equal(a.masks, b.masks) and torch.equal(a.missing, b.missing)
    assert torch.equal(a.rigs[0].R, b.rigs[0].R) and a.rigs[0] is a.rigs[1]  # one calibration for the sequence
    c = apply(masks, [rig, rig], cond, "P1", "walk")
    assert not torch.equal(a.masks, c.masks)
    assert not a.masks[a.missing].any()
    other = apply(masks, [rig, rig], Condition(**{**cond.to_dict(), "seed": 5}), "P1+top", "walk")
    assert not torch.equal(a.masks, other.masks)
    # a frame's draws depend on its number, not on the frames processed with it
    alone = apply(masks[1:], [rig], cond, "P1+top", "walk", frames=[1])
    assert torch.equal(alone.masks[0], a.masks[1]) and torch.equal(alone.missing[0], a.missing[1])
    assert torch.equal(alone.rigs[0].R, a.rigs[0].R)  # the calibration is the studio's


def test_render_under_sync_and_shadow(studio):
    body, motion, rig = studio
    ideal = render(body, motion, [2, 3], [rig] * 2)
    assert torch.equal(ideal, body.render(motion[[2, 3]], rig))
    shifted = render(body, motion, [2, 3], [rig] * 2, Condition(sync_frames=0.5, seed=1), "P1+top")
    assert not torch.equal(shifted, ideal)
    shadowed = render(body, motion, [2, 3], [rig] * 2, Condition(shadow_m=0.8), "P1+top")
    assert not (ideal & ~shadowed).any() and shadowed.sum() > ideal.sum()
    assert generator(Condition(seed=1), "a").initial_seed() != generator(Condition(seed=1), "b").initial_seed()


@pytest.mark.parametrize("name", ["simple", "mesh"])
def test_clothing_widens_the_trunk_and_thighs_on_the_same_skeleton(name):
    from torchcap.bodies import make, segment_names
    from torchcap.cameras.presets import preset_rigs
    from torchcap.conditions.clothing import CLOTHED, clothed
    from torchcap.motions import poses

    body = make(name)
    worn = clothed(body, 20.0)
    for dim, grown in zip(body.shape_layout.names, (worn.shape - body.shape).tolist()):
        assert grown == pytest.approx(0.02 if dim in CLOTHED else 0.0, abs=1e-12), dim
    motion = poses(body, "walk")[:2]
    for part in ("starts", "ends"):  # the clothes carry no joint
        assert torch.equal(getattr(body(motion), part), getattr(worn(motion), part))
    names = segment_names(name)
    widened = [j for j, n in enumerate(names) if n.split()[-1] in ("breast", "trunk", "thigh")]
    if name == "simple":  # hand-checked: each side of a thigh 10 mm out, the trunk's mean half width too
        grown = worn.axis_radii - body.axis_radii
        assert grown[widened].tolist() == pytest.approx([0.01] * 3)
        assert grown[[j for j in range(len(names)) if j not in widened]].abs().max() == 0
    else:  # the trunk's and thighs' vertices 37/35 and 16/14 as far from their axes, the others where they were
        seg = body.vertex_segments
        moved = (worn.rest_vertices - body.rest_vertices).norm(dim=-1)
        assert moved[~torch.isin(seg, torch.tensor(widened))].max() == 0 and moved.max() > 0.005
        for j, ratio in zip(widened, (37 / 35, 16 / 14, 16 / 14)):
            plain_d, worn_d = (_off_axis(body, b.rest_vertices[seg == j], j) for b in (body, worn))
            far = plain_d > 1e-3
            assert torch.allclose(worn_d[far] / plain_d[far], torch.tensor(ratio, dtype=plain_d.dtype)), names[j]
    rig = preset_rigs("P1+top", motion)[0]
    plain = render(body, motion, [0, 1], [rig] * 2)
    dressed = render(body, motion, [0, 1], [rig] * 2, Condition(clothing_mm=20.0), "P1+top")
    # a superset (the mesh's seams between a widened and a plain segment fold by a pixel here and there)
    assert (plain & ~dressed).sum() <= (0 if name == "simple" else 1e-3 * plain.sum())
    assert (dressed & ~plain).sum() > 0.03 * plain.sum()
    assert clothed(body, 0.0) is body


def _off_axis(body, vertices: torch.Tensor, j: int) -> torch.Tensor:
    """``(V,)`` distance of rest ``vertices`` ``(V, 3)`` from the axis of ``body``'s segment ``j``."""
    axis = body.rest_ends[j] - body.rest_joints[j]
    axis = axis / axis.norm()
    rel = vertices - body.rest_joints[j]
    return (rel - (rel @ axis)[:, None] * axis).norm(dim=-1)


def test_clothing_refused_beyond_a_body():
    from torchcap.bodies import make
    from torchcap.conditions.clothing import clothed

    with pytest.raises(TorchcapError, match="clothing_mm must be below 100 mm"):
        parse_conditions(["ideal", "coat"], {"coat": {"clothing_mm": 100}})
    body = make("simple")
    shape = body.shape.clone()
    shape[body.shape_layout.names.index("thigh_width")] = 0.27
    wide = body.with_shape(shape)
    with pytest.raises(TorchcapError, match="clothing_mm = 30: thigh_width = 0.3 m is not a human dimension"):
        clothed(wide, 30.0)


@pytest.mark.parametrize("listed, defined, message", [
    (["ideal", "bad"], {"bad": {"mask_jitter": 1.0}}, "unknown key 'mask_jitter'"),
    (["ideal", "bad"], {"bad": {"calib_pos_mm": -1.0}}, "condition.bad.calib_pos_mm must not be negative"),
    (["ideal", "bad"], {"bad": {"drop": 1.0}}, "condition.bad.drop must be below 1"),
    (["ideal", "bad"], {"bad": {"holes": "x"}}, "condition.bad.holes must be a number"),
    (["ideal", "realistic"], {}, "lists 'realistic', but there is no [condition.realistic] table"),
    (["ideal"], {"realistc": {"drop": 0.1}}, "[condition.realistc] is defined but not listed"),
    (["ideal", "ideal"], {}, "lists a name twice"),
    (["ideal"], {"ideal": {}}, "built in"),
    ("ideal", {}, "must be a non-empty list"),
])
def test_bad_condition_configs(listed, defined, message):
    with pytest.raises(TorchcapError) as err:
        parse_conditions(listed, defined, "c.toml")
    assert message in str(err.value)


def test_lists_in_a_table_give_one_set_per_level_and_seed():
    out = parse_conditions(["ideal", "rot"], {"rot": {"calib_rot_deg": [0.1, 0.5], "seed": [0, 1]}})
    assert list(out) == ["ideal", "rot(calib_rot_deg=0.1, seed=0)", "rot(calib_rot_deg=0.1, seed=1)",
                         "rot(calib_rot_deg=0.5, seed=0)", "rot(calib_rot_deg=0.5, seed=1)"]
    assert out["rot(calib_rot_deg=0.5, seed=1)"] == Condition(calib_rot_deg=0.5, seed=1)
    for bad, message in (({"drop": []}, "empty list"), ({"drop": [0.1, 0.1]}, "a value twice"),
                         ({"drop": [0.1, 2.0]}, "drop must be below 1")):
        with pytest.raises(TorchcapError, match=message):
            parse_conditions(["x"], {"x": bad})


def test_conditions_parsed_in_order():
    out = parse_conditions(["realistic", "ideal"], {"realistic": {"mask_jitter_px": 1, "seed": 3,
                                                                 "mask_erode_px": -1}})
    assert list(out) == ["realistic", "ideal"] and out["ideal"] is IDEAL
    assert out["realistic"] == Condition(mask_jitter_px=1.0, seed=3, mask_erode_px=-1.0)
    assert parse_conditions(None, None) == {"ideal": IDEAL}


# --- conditions as a sweep axis ------------------------------------------------------------------------------

SWEEP = """motions = ["walk"]
rigs = ["P1+top"]
voxel_mm = [50]
frames = "0:3"
conditions = ["ideal", "noisy", "dropped", "late", "clothed", "jitter"]

[condition.clothed]
clothing_mm = 30

[condition.jitter]
mask_jitter_px = [1.0, 4.0]
seed = [0, 1]

[condition.noisy]
mask_jitter_px = 1.0
calib_rot_deg = 0.2
calib_pos_mm = 5.0

[condition.dropped]
drop = 0.4
seed = 2

[condition.late]
sync_frames = 0.5

[fit]
objective = ["paper"]
tracking = "paper"
max_iterations = 20
max_iterations_first = 40
"""


@pytest.fixture(scope="module")
def conditions_sweep(tmp_path_factory):
    from torchcap.sweep import run

    out = tmp_path_factory.mktemp("conditions")
    (out / "c.toml").write_text(SWEEP)
    (out / "ideal.toml").write_text(SWEEP.split("conditions =")[0] + "[fit]" + SWEEP.split("[fit]")[1])
    table = run(out / "c.toml", out / "run")
    return out, table


def test_conditions_are_one_more_axis(conditions_sweep):
    from torchcap.sweep import run

    out, table = conditions_sweep
    jitter = [f"jitter(mask_jitter_px={j}, seed={s})" for j in (1, 4) for s in (0, 1)]
    assert list(dict.fromkeys(table["condition"])) == ["ideal", "noisy", "dropped", "late", "clothed"] + jitter
    assert (table.groupby("condition").size() == 3).all()
    ideal = run(out / "ideal.toml")  # the same rows without the axis: the ideal rows are those numbers
    mine = table[table["condition"] == "ideal"].reset_index(drop=True)
    assert (ideal["condition"] == "ideal").all()
    for column in ("posture_error_mm", "hull_volume_m3", "boundary_voxels", "iterations"):
        assert mine[column].tolist() == ideal[column].tolist(), column
    noisy = table[table["condition"] == "noisy"].reset_index(drop=True)
    assert (noisy["hull_volume_m3"] != mine["hull_volume_m3"]).all()
    clothed = table[table["condition"] == "clothed"].reset_index(drop=True)  # the same skeleton, wider
    assert (clothed["hull_volume_m3"] > mine["hull_volume_m3"]).all()
    assert (clothed["true_volume_m3"] == mine["true_volume_m3"]).all()  # the model's, not the clothes'
    assert table["posture_error_mm"].notna().all()


def test_a_missing_mask_leaves_its_camera_out(conditions_sweep, studio):
    """A dropped camera carves nothing away: the hull is the one of the other cameras (larger or equal), and the
    frames where no camera dropped out have the ideal hull."""
    from torchcap.cameras import RigBatch
    from torchcap.cameras.presets import preset
    from torchcap.carving.carve import carve
    from torchcap.carving.grid import VoxelGrid

    out, table = conditions_sweep
    body, motion, _ = studio
    rig = preset("P1+top")
    masks = body.render(motion[:3], rig)
    cond = Condition(drop=0.4, seed=2)
    degraded = apply(masks, [rig] * 3, cond, "P1+top", "walk", [0, 1, 2])
    assert degraded.missing.any() and not degraded.missing.all(1).any()  # the seed drops some, never all
    grid = VoxelGrid.from_bounds(voxel_size=0.05)
    dropped = table[table["condition"] == "dropped"].set_index("frame")
    ideal = table[table["condition"] == "ideal"].set_index("frame")
    for f in range(3):
        keep = (~degraded.missing[f]).nonzero()[:, 0].tolist()
        expect = carve(masks[f:f + 1, keep], RigBatch.stack([rig[keep]]), [grid])[0]
        assert dropped.loc[f, "boundary_voxels"] == expect.boundary_voxels
        assert dropped.loc[f, "hull_volume_m3"] == pytest.approx(expect.volume_m3, abs=1e-12)
        assert dropped.loc[f, "hull_volume_m3"] >= ideal.loc[f, "hull_volume_m3"] - 1e-12
        if not degraded.missing[f].any():
            assert dropped.loc[f, "hull_volume_m3"] == ideal.loc[f, "hull_volume_m3"]


def test_a_conditions_sweep_resumes_reports_and_views(conditions_sweep):
    import re

    import pandas as pd

    from torchcap.report import write_report
    from torchcap.sweep import Store, load_config, plan
    from torchcap.view.sources import load_sweep

    out, table = conditions_sweep
    config = load_config(out / "c.toml")
    assert plan(config, Store(out / "run", config).done()) == []
    assert load_sweep(out / "run")[0].conditions == config.conditions  # the stored config keeps the sets
    report = write_report(out / "run").read_text()
    assert "P1+top, 50 mm, noisy" in report and "P1+top, 50 mm, late" in report
    from torchcap.testing import page_json

    data = page_json((out / "run" / "views.html").read_text())
    results = pd.read_csv(out / "run" / "results.csv")
    for name in ("noisy", "dropped", "late"):
        (k,) = re.findall(rf"\[P1\+top, 50 mm, {name}\]\(views\.html#seq=(\d+)\)", report)
        seq = data["sequences"][int(k)]
        rows = results[results["condition"] == name].set_index("frame")
        # the page's hulls are the ones the sweep carved under the condition
        assert seq["voxelCounts"] == rows.loc[seq["frames"], "boundary_voxels"].tolist(), name
    # the curve: its figure and its budget, computed from the results
    assert (out / "run" / "condition-jitter.png").is_file() and "jitter(" not in report.split("## Conditions")[0]
    ideal = results[results["condition"] == "ideal"]["posture_error_mm"].mean()
    means = [np.mean([results[results["condition"] == f"jitter(mask_jitter_px={j}, seed={s})"]["posture_error_mm"]
                      .mean() for s in (0, 1)]) for j in (1, 4)]
    (line,) = [row for row in report.splitlines() if row.startswith("| jitter | `mask_jitter_px`")]
    assert f"| {ideal:.2f} | {means[1]:.2f} at 4 |" in line
    expect = crossing(np.array([0.0, 1.0, 4.0]), np.array([ideal, *means]), ideal + 2)
    assert ("beyond 4 px" if expect is None else f"{expect:.3g} px") in line
    assert "| noisy | mask_jitter_px = 1, calib_rot_deg = 0.2, calib_pos_mm = 5 |" in report


def test_budget_crossings_hand_checked():
    levels = np.array([0.0, 1.0, 2.0, 4.0])
    errors = np.array([5.0, 6.0, 9.0, 13.0])
    assert crossing(levels, errors, 7.0) == pytest.approx(1 + 1 / 3)  # between 6 at 1 and 9 at 2
    assert crossing(levels, errors, 10.0) == pytest.approx(2.5)
    assert crossing(levels, errors, 14.0) is None
    assert crossing(levels, errors, 5.0) == 0.0
    sets = parse_conditions(["ideal", "j", "r"], {"j": {"mask_jitter_px": [1, 2], "seed": [0, 3]},
                                                  "r": {"drop": [0.1, 0.2], "holes": [0.1, 0.2]}})
    found = curves(sets)
    assert list(found) == ["j"]  # r varies two magnitudes: no curve
    assert found["j"][0] == "mask_jitter_px" and sorted(set(found["j"][1].values())) == [1.0, 2.0]


def test_render_under_a_condition_records_what_the_sweep_saw(conditions_sweep, tmp_path, capsys):
    """`render --conditions --condition` writes the masks and calibration of the sweep's studio (a missing mask is a
    missing file, which `carve` leaves out): carving them gives the sweep's hulls."""
    import json

    from torchcap.bodies import make
    from torchcap.cameras.calibration import read_calibration
    from torchcap.cameras.presets import preset
    from torchcap.cli import main
    from torchcap.conditions import calibrated
    from torchcap.io import find_masks, read_masks
    from torchcap.sweep import load_config

    out, table = conditions_sweep
    config = load_config(out / "c.toml")
    body = make("simple")
    rig = preset("P1+top")
    for name in ("noisy", "dropped", "late", "clothed"):
        folder = tmp_path / name
        assert main(["render", "--motion", "walk", "--rig", "P1+top", "--frames", "0:3", "--conditions",
                     str(out / "c.toml"), "--condition", name, "--out", str(folder), "--quiet"]) == 0
        capsys.readouterr()
        cond = config.condition(name)  # the sweep's masks and calibration of this studio, made again
        seen = apply(render(body, body.motion("walk"), [0, 1, 2], [rig] * 3, cond, "P1+top"), [rig] * 3, cond,
                     "P1+top", "walk", [0, 1, 2])
        found = find_masks(folder / "masks", rig)
        masks, _ = read_masks(found, rig, [0, 1, 2])
        assert torch.equal(found.missing(rig.names, [0, 1, 2]), seen.missing) and torch.equal(masks, seen.masks)
        given = read_calibration(folder / "calibration.toml")
        assert torch.allclose(given.R, calibrated([rig], cond, "P1+top")[0].R, atol=1e-12)
        assert main(["carve", "--calib", str(folder / "calibration.toml"), "--masks", str(folder / "masks"),
                     "--voxel", "50", "--json", "--quiet"]) == 0
        rows = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
        swept = table[table["condition"] == name].set_index("frame").loc[[0, 1, 2], "boundary_voxels"]
        # through the calibration file's Rodrigues vectors R moves by ~1e-16, which flips a few voxels whose
        # lattice vertices project onto pixel edges: the hulls agree to 1 %
        assert np.allclose([r["boundary_voxels"] for r in rows], swept, rtol=0.01), name
    true = read_calibration(tmp_path / "noisy" / "calibration_true.toml")
    given = read_calibration(tmp_path / "noisy" / "calibration.toml")
    assert torch.allclose(true.R, preset("P1+top").R, atol=1e-12) and not torch.allclose(given.R, true.R)
    assert not (tmp_path / "late" / "calibration_true.toml").exists()  # timing leaves the calibration alone
    written = sum(len(list((tmp_path / "dropped" / "masks" / c).iterdir())) for c in preset("P1+top").names)
    assert written < 15  # 3 frames x 5 cameras, some missing
    assert main(["render", "--motion", "walk", "--rig", "P1", "--condition", "noisy", "--out",
                 str(tmp_path / "x")]) == 2
    assert "--conditions FILE and --condition NAME go together" in capsys.readouterr().err
    assert main(["render", "--motion", "walk", "--rig", "P1", "--conditions", str(out / "c.toml"), "--condition",
                 "nope", "--out", str(tmp_path / "x")]) == 2
    assert "defines no condition 'nope'" in capsys.readouterr().err


def test_carve_and_capture_clean_ragged_masks(tmp_path, capsys):
    """``--clean-px``: the majority filter on the masks as read; on ragged outlines the hull comes back towards the
    one of clean masks."""
    import json

    from torchcap.cli import main

    (tmp_path / "c.toml").write_text('conditions = ["ragged"]\n[condition.ragged]\nmask_jitter_px = 1.0\n')
    volumes = {}
    for name, extra in (("ideal", []), ("ragged", ["--conditions", str(tmp_path / "c.toml"), "--condition",
                                                   "ragged"])):
        assert main(["render", "--motion", "walk", "--rig", "P1+top", "--frames", "0:2", "--out",
                     str(tmp_path / name), "--quiet", *extra]) == 0
    for name, clean in (("ideal", "0"), ("ragged", "0"), ("ragged", "1.5")):
        capsys.readouterr()
        assert main(["carve", "--calib", str(tmp_path / name / "calibration.toml"), "--masks",
                     str(tmp_path / name / "masks"), "--voxel", "40", "--json", "--quiet", "--clean-px", clean]) == 0
        volumes[name, clean] = [json.loads(line)["volume_m3"] for line in capsys.readouterr().out.strip().splitlines()]
    ideal, ragged, cleaned = (np.array(volumes[k]) for k in (("ideal", "0"), ("ragged", "0"), ("ragged", "1.5")))
    assert (abs(cleaned - ideal) < 0.5 * abs(ragged - ideal)).all(), (ideal, ragged, cleaned)
    with pytest.raises(SystemExit) as stop:  # argparse's refusal
        main(["capture", "--calib", str(tmp_path / "ideal" / "calibration.toml"), "--masks",
              str(tmp_path / "ideal" / "masks"), "--voxel", "40", "--heading", "0", "--clean-px", "-1",
              "--out", str(tmp_path / "p.csv")])
    assert stop.value.code == 2
    assert "--clean-px: must be a number of pixels" in capsys.readouterr().err


def test_tolerance_lowers_the_distance_maps_per_view():
    from torchcap.fitting.targets import silhouette_distance_maps

    masks = torch.zeros(2, 1, 1, 9, dtype=torch.bool)
    masks[:, 0, 0, 0] = True
    strict = silhouette_distance_maps(masks)
    assert strict[0, 0, 0].tolist() == list(range(9))  # hand-checked: the distance along the row
    tolerant = silhouette_distance_maps(masks, [0.0, 2.5])
    assert torch.equal(tolerant[0], strict[0])
    assert tolerant[1, 0, 0].tolist() == [0, 0, 0, 0.5, 1.5, 2.5, 3.5, 4.5, 5.5]
    assert torch.equal(silhouette_distance_maps(masks, 2.5)[1], tolerant[1])


TOLERANT = """
motions = ["walk"]
rigs = ["P1+top"]
voxel_mm = [50]
frames = "0:2"
conditions = ["ideal", "tolerant"]

[condition.tolerant]
tolerance_px = 1.5

[fit]
objective = ["improved"]
tracking = "paper"
max_iterations = 15
max_iterations_first = 30
"""


def test_a_condition_s_tolerance_reaches_its_rows_fits_only(tmp_path):
    """The tolerance changes neither the masks nor the hulls, only the improved objective's rows of its condition."""
    from torchcap.sweep import run

    (tmp_path / "t.toml").write_text(TOLERANT)
    table = run(tmp_path / "t.toml", tmp_path / "out").set_index(["condition", "frame"])
    ideal, tolerant = table.loc["ideal"], table.loc["tolerant"]
    assert (ideal["hull_volume_m3"] == tolerant["hull_volume_m3"]).all()
    assert (ideal["posture_error_mm"] != tolerant["posture_error_mm"]).all()


FAILING = """
title = "silhouettes eroded away"
motions = ["walk"]
rigs = ["P1"]
voxel_mm = [100]
frames = "0:3"
image_size = [128, 128]
conditions = ["ideal", "gone", "dropped"]

[condition.gone]
mask_erode_px = 40

[condition.dropped]
drop = 0.9
seed = 1

[fit]
objective = ["paper"]
tracking = "paper"
max_iterations = 10
max_iterations_first = 20
"""


def test_frames_without_a_hull_are_recorded_as_failed_and_the_sweep_goes_on(tmp_path, capsys):
    """Masks eroded to nothing, or every camera's mask missing: an empty hull (not the whole grid), recorded in
    results' status, warned about and reported, and no crash or NaN."""
    import pandas as pd

    from torchcap.cli import main
    from torchcap.report import write_report

    (tmp_path / "s.toml").write_text(FAILING)
    code = main(["sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / "run"), "--quiet", "--no-report"])
    out, _ = capsys.readouterr()
    assert code == 0
    table = pd.read_csv(tmp_path / "run" / "results.csv")
    assert set(table.loc[table["condition"] == "ideal", "status"]) == {"ok"}
    assert set(table.loc[table["condition"] == "gone", "status"]) == {"empty hull"}
    dropped = table[table["condition"].str.startswith("dropped")]
    assert (dropped["status"] == "empty hull").any()
    empty = table[table["status"] == "empty hull"]
    assert (empty["inner_voxels"] == 0).all() and (empty["boundary_voxels"] == 0).all()
    assert table["posture_error_mm"].notna().all()
    assert "frames failed (empty hull" in out
    report = write_report(tmp_path / "run").read_text()
    assert "## Failed frames" in report and "3 of 3 frames failed" in report
