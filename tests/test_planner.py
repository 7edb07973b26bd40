"""The studio planner: its config's refusals, the search space (every point a place on the allowed surfaces,
feasibility as the presets' test of the view), the screen, a small plan end to end (deterministic, resumable per
generation, the same on Dask workers) and its report."""

from __future__ import annotations

import itertools
import math
import shutil

import numpy as np
import pandas as pd
import pytest
import torch

from torchcap.cameras.presets import preset, sees_box
from torchcap.cli import main
from torchcap.errors import TorchcapError
from torchcap.planner import check_screen, parse_plan, run_plan
from torchcap.planner.confirm import presets_with
from torchcap.planner.evaluate import screen, screen_frame_ids
from torchcap.planner.space import MAX_FOV_DEG, Space, camera_rig, perimeter_points, surface_points

HALL = {"cameras": 3, "room": [-6, -6, 0, 6, 6, 4], "mount": ["walls", "ceiling"], "height": [0.5, 4.0],
        "motions": ["walk"]}


def plan(**changes) -> dict:
    return {**HALL, **changes}


# --- the config ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("changes, key", [
    ({"room": [-1, -1, 0, 1, 1, 4]}, "room"),            # does not contain the active area
    ({"cameras": 0}, "cameras"),
    ({"mount": []}, "mount"),
    ({"mount": ["floor"]}, "mount"),
    ({"height": [0.5, 5.0]}, "height"),                  # above the ceiling
    ({"height": [-1.0, 2.0]}, "height"),                 # below the floor
    ({"population": 1}, "population"),
    ({"colour": "red"}, "colour"),                       # unknown key
    ({"lens": [900, 300]}, "lens"),
    ({"aim": "sideways"}, "aim"),
    ({"motions": ["moonwalk"]}, "motions"),
    ({"validate": ["walk", "walk"]}, "validate"),
    ({"objective": "best"}, "objective"),
    ({"screen_frames": 100}, "screen_frames"),
    ({"condition": "realistic"}, "condition"),           # a name without its table
    ({"frames": "50:60"}, "frames"),
])
def test_bad_plans_are_refused_with_the_key_named(changes, key):
    with pytest.raises(TorchcapError, match=f"'?{key}"):
        parse_plan(plan(**changes))


def test_bad_plan_on_the_command_line_exits_2_before_any_work(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("cameras = 0\nroom = [-6, -6, 0, 6, 6, 4]\n")
    assert main(["plan", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "'cameras'" in capsys.readouterr().err
    assert not (tmp_path / "out" / "plan.csv").exists()


def test_a_plan_under_a_condition_names_its_table():
    config = parse_plan(plan(condition={"realistic": {"mask_jitter_px": 1.0, "drop": 0.1}}))
    assert config.condition == "realistic" and config.condition_set.mask_jitter_px == 1.0
    with pytest.raises(TorchcapError, match="one"):
        parse_plan(plan(condition={"a": {"drop": 0.1}, "b": {"drop": 0.2}}))


# --- the space ---------------------------------------------------------------------------------------------------


def _perimeter_reference(u: float, room) -> tuple[float, float]:
    """Walk the rectangle's edges counter-clockwise from (x0, y0) for u of its length."""
    x0, y0, _, x1, y1, _ = room
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
    left = (u % 1.0) * 2 * ((x1 - x0) + (y1 - y0))
    for (ax, ay), (bx, by) in itertools.pairwise(corners):
        length = math.hypot(bx - ax, by - ay)
        if left <= length:
            return ax + (bx - ax) * left / length, ay + (by - ay) * left / length
        left -= length
    return x0, y0


def test_perimeter_points_match_walking_the_edges():
    room = (-6.0, -3.0, 0.0, 4.0, 5.0, 4.0)
    u = torch.rand(500, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 3 - 1
    got = perimeter_points(u, room)
    want = torch.tensor([_perimeter_reference(float(v), room) for v in u], dtype=torch.float64)
    assert torch.allclose(got, want, atol=1e-9)


@pytest.mark.parametrize("mount", [("walls",), ("ceiling",), ("walls", "ceiling")])
def test_every_point_of_the_unit_square_is_on_an_allowed_surface(mount):
    room, heights = (-6.0, -5.0, 0.0, 6.0, 7.0, 4.0), (0.5, 3.5)
    uv = torch.rand(20000, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    uv = torch.cat([uv, torch.tensor(list(itertools.product([0.0, 0.5, 1.0], repeat=2)), dtype=torch.float64)])
    p = surface_points(uv, room, mount, heights)
    x, y, z = p.unbind(-1)
    ceiling = torch.isclose(z, torch.tensor(4.0, dtype=torch.float64)) & (x >= -6 - 1e-9) & (x <= 6 + 1e-9) & (
        y >= -5 - 1e-9) & (y <= 7 + 1e-9)
    on_wall = (torch.isclose(x, torch.tensor(-6.0, dtype=torch.float64)) | torch.isclose(x, torch.tensor(
        6.0, dtype=torch.float64)) | torch.isclose(y, torch.tensor(-5.0, dtype=torch.float64)) | torch.isclose(
        y, torch.tensor(7.0, dtype=torch.float64))) & (z >= 0.5 - 1e-9) & (z <= 3.5 + 1e-9)
    allowed = (ceiling if "ceiling" in mount else torch.zeros_like(ceiling)) | (
        on_wall if "walls" in mount else torch.zeros_like(on_wall))
    assert bool(allowed.all())
    if mount == ("walls", "ceiling"):  # both surfaces are reached, in proportion to their areas
        share = float(ceiling.double().mean())
        assert 0.25 < share < 0.75


def test_the_concentric_chart_is_continuous_where_the_walls_meet_the_ceiling():
    room, heights = (-6.0, -6.0, 0.0, 6.0, 6.0, 4.0), (0.5, 4.0)
    from torchcap.planner.space import ceiling_share

    r0 = ceiling_share(room, heights)
    t = torch.linspace(-1, 1, 101, dtype=torch.float64)
    for eps in (-1e-9, 1e-9):  # just inside and just outside the inner square's right edge
        uv = torch.stack([torch.full_like(t, (1 + r0 + eps) / 2), (1 + r0 * t) / 2], -1)
        p = surface_points(uv, room, ("walls", "ceiling"), heights)
        assert torch.allclose(p[:, 0], torch.full_like(t, 6.0), atol=1e-6)
        assert torch.allclose(p[:, 2], torch.full_like(t, 4.0), atol=1e-6)


def test_feasible_cameras_see_the_active_area_as_the_presets_test_it():
    config = parse_plan(plan(cameras=4))
    space = Space(config)
    x = torch.rand(300, space.dims, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    rigs, ok = space.rigs(x)
    assert ok.any() and (~ok).any() is not None
    for rig, row in zip(rigs, ok):
        seen = sees_box(rig, config.active)
        assert bool(seen[row].all())  # a feasible camera keeps every corner of the active area in its image
        fov = 2 * torch.rad2deg(torch.atan(rig.sizes[:, 0] / 2 / rig.K[:, 0, 0]))
        assert bool((fov[row] <= MAX_FOV_DEG + 1e-6).all())


def test_a_camera_inside_or_beside_the_active_area_is_infeasible():
    config = parse_plan(plan(cameras=2))
    centres = torch.tensor([[0.0, 0.0, 1.0], [6.0, 0.0, 1.0]], dtype=torch.float64)
    aims = torch.tensor([[1.0, 0.0, 1.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    _, ok = camera_rig(centres, aims, None, config)
    assert ok.tolist() == [False, True]


def test_a_searched_focal_length_is_shortened_to_keep_the_area_in_view():
    config = parse_plan(plan(cameras=1, lens=[200, 5000]))
    centre = torch.tensor([[6.0, 0.0, 1.0]], dtype=torch.float64)
    aim = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    rig, ok = camera_rig(centre, aim, torch.tensor([5000.0], dtype=torch.float64), config)
    assert ok.tolist() == [True] and float(rig.K[0, 0, 0]) < 5000 and bool(sees_box(rig, config.active).all())
    narrow = parse_plan(plan(cameras=1, lens=[2000, 5000]))  # even f_min cannot see it all
    _, ok = camera_rig(centre, aim, torch.tensor([3000.0], dtype=torch.float64), narrow)
    assert ok.tolist() == [False]


def test_the_first_mean_spreads_the_cameras_round_the_room():
    for mount in (["walls"], ["ceiling"], ["walls", "ceiling"]):
        config = parse_plan(plan(cameras=4, mount=mount))
        space = Space(config)
        rigs, ok = space.rigs(torch.tensor([space.start()], dtype=torch.float64))
        assert bool(ok.all())
        centres = rigs[0].centres
        assert torch.pdist(centres[:, :2]).min() > 2.0


def test_presets_with_a_camera_count():
    assert presets_with(3) == ["TRI"]
    assert set(presets_with(4)) == {"P1", "P2", "P3", "ORT", "ORT90", "TRI+top"}
    assert "P1+top" in presets_with(5)


# --- the screen -----------------------------------------------------------------------------------------------


def test_screen_frames_are_spread_after_the_first():
    assert screen_frame_ids(42, 3) == [7, 21, 35]
    assert screen_frame_ids(5, 10) == [1, 2, 3, 4]
    assert all(1 <= f < 40 for f in screen_frame_ids(40, 7))


def test_the_screen_ranks_a_spread_rig_before_cameras_huddled_together():
    config = parse_plan(plan(cameras=4, screen_frames=1, screen_iterations=20, objective="paper", voxel_mm=50))
    spread = preset("P1")
    huddle_centres = torch.tensor([[6.0, 0.0, 1.0], [6.0, 0.3, 1.2], [6.0, -0.3, 1.0], [6.0, 0.0, 1.4]],
                                  dtype=torch.float64)
    huddle, ok = camera_rig(huddle_centres, torch.tensor([[0.0, 0.0, 1.1]] * 4, dtype=torch.float64), None, config)
    assert bool(ok.all())
    scores = screen(config, [spread, huddle])
    assert bool(torch.isfinite(scores.error_mm).all()) and scores.error_mm[0] < scores.error_mm[1]
    assert scores.volume_ratio[0] < scores.volume_ratio[1]  # the huddle carves a much fatter hull


# --- a small plan, end to end --------------------------------------------------------------------------------

TINY = plan(generations=2, population=3, screen_frames=1, screen_iterations=5, objective="paper", voxel_mm=70,
            finalists=2, frames="0:3", validate=["run"], validate_objectives=["paper"], title="tiny")


def test_a_small_plan_end_to_end_resumes_to_the_same_best_rig(tmp_path):
    once = tmp_path / "once"
    outcome = run_plan(parse_plan(TINY), once)
    rows = pd.read_csv(once / "plan.csv")
    assert len(rows) == 6 and rows["generation"].tolist() == [0, 0, 0, 1, 1, 1]
    assert (once / "best.toml").is_file() and (once / "validate" / "results.csv").is_file()
    finals = pd.read_csv(once / "finalists.csv")
    assert len(finals) == 2 and finals["full_error_mm"].is_monotonic_increasing
    assert outcome["best"] == finals["rig"].iloc[0]
    validated = pd.read_csv(once / "validate" / "results.csv")
    assert set(validated["rig"]) == {"best.toml", "TRI", "P1+top"} and set(validated["motion"]) == {"run"}
    # the same plan interrupted after its first generation, then rerun with the same command
    twice = tmp_path / "twice"
    run_plan(parse_plan({**TINY, "generations": 1}), twice, validate=False)
    shutil.rmtree(twice / "finalists")
    (twice / "best.toml").unlink()
    np.random.seed(12345)  # a rerun is a new process: numpy's global generator is not where the first run left it
    run_plan(parse_plan(TINY), twice)
    pd.testing.assert_frame_equal(pd.read_csv(twice / "plan.csv"), rows)
    assert (twice / "best.toml").read_text() == (once / "best.toml").read_text()
    # a rerun of a finished plan computes nothing new and keeps its answer
    run_plan(parse_plan(TINY), once)
    pd.testing.assert_frame_equal(pd.read_csv(once / "plan.csv"), rows)
    assert main(["report", str(once)]) == 0
    text = (once / "report.md").read_text()
    for heading in ("## What the search found", "## The best rig", "## The search", "## Finalists",
                    "## Against the presets on held-out motions"):
        assert heading in text
    assert (once / "fitness.png").is_file() and (once / "rig.png").is_file()
    best = finals.iloc[0]
    assert f"{best['full_error_mm']:.2f} mm" in text


def test_a_plan_refuses_a_folder_of_another_plan(tmp_path):
    run_plan(parse_plan({**TINY, "generations": 1, "validate": []}), tmp_path / "p", validate=False)
    with pytest.raises(TorchcapError, match="different settings"):
        run_plan(parse_plan({**TINY, "generations": 1, "seed": 5}), tmp_path / "p")


def test_infeasible_candidates_are_scored_not_fatal(tmp_path):
    # a room hardly larger than the active area: most places are too close to see all of it
    cramped = {**TINY, "room": [-2.3, -2.3, 0, 2.3, 2.3, 2.6], "height": [0.5, 2.6], "generations": 1,
               "population": 8, "validate": []}
    config = parse_plan(cramped)
    from torchcap.planner.search import INFEASIBLE_MM, Workers, search

    rows = search(config, None, Workers())
    assert (~rows["feasible"]).any()
    bad = rows[~rows["feasible"]]
    assert (bad["fitness"] >= INFEASIBLE_MM).all() and bad["screen_error_mm"].isna().all()


def test_screen_check_ranks_random_rigs(tmp_path):
    config = parse_plan({**TINY, "validate": []})
    from torchcap.planner.search import Workers

    table = check_screen(config, tmp_path, 3, Workers(), progress=False)
    assert len(table) == 3 and table["full_error_mm"].notna().all() and np.isfinite(table["screen_error_mm"]).all()
    assert (tmp_path / "screen-check.csv").is_file()


def test_the_screen_is_the_same_on_dask_workers(tmp_path):
    pytest.importorskip("distributed")
    config = parse_plan({**TINY, "generations": 1, "validate": []})
    from torchcap.planner.search import Workers, search

    serial = search(config, None, Workers())
    pool = Workers(workers=2)
    try:
        spread = search(config, None, pool)
    finally:
        pool.close()
    pd.testing.assert_frame_equal(serial, spread)
