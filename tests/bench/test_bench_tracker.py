"""benchmarks.bench_tracker: the simulated scene and what it reports."""
import math

import numpy as np

from benchmarks import bench_tracker


def test_make_scene_shapes_and_truth():
    scene = bench_tracker.make_scene(num_objects=5, frames=4, area_m=100.0, clutter=3, seed=0)
    assert len(scene) == 4
    for f in scene:
        n = f["boxes"].shape[0]
        assert f["boxes"].shape == (n, 4) and f["scores"].shape == (n,) and f["positions"].shape == (n, 2)
        assert (f["object_ids"] == 0).sum() == 3  # the clutter
        assert 3 <= n <= 8
        assert (f["boxes"][:, 2:] > f["boxes"][:, :2]).all()
        # boxes are the positions in pixels (PX_PER_M pixels a metre)
        centre = 0.5 * (f["boxes"][:, :2] + f["boxes"][:, 2:])
        np.testing.assert_allclose(centre, f["positions"] * bench_tracker.PX_PER_M, rtol=1e-5)


def test_px_per_m_is_the_nadir_gsd_of_the_m210_1080p_at_80_m():
    # footprint width 2 * 80 m * tan(28.56 deg) = 87.1 m over 1920 px: 22.05 px per metre
    assert math.isclose(bench_tracker.PX_PER_M, 22.05, abs_tol=0.01)


def test_id_purity_by_hand():
    # track 1: objects 7, 7, 8 -> 2 of 3 pure; track 2: 9 -> 1 of 1
    assert math.isclose(bench_tracker.id_purity([(1, 7), (1, 7), (1, 8), (2, 9)]), 3 / 4)
    assert math.isnan(bench_tracker.id_purity([]))


def test_run_keeps_identities_of_spread_objects():
    rows = bench_tracker.run([5], frames=40, clutter=2, seed=1)
    assert {(r["scene"], r["space"], r["assignment"]) for r in rows} == {
        (scene, space, rule) for scene in ("spread", "crowded") for space in ("ground", "pixel")
        for rule in ("cost_limited", "max_matches")}
    spread = [r for r in rows if r["scene"] == "spread"]
    for r in spread:
        # five objects 10s of metres apart, seen 9 frames in 10: five confirmed tracks, one identity each
        assert r["confirmed_tracks"] == 5 and r["id_purity"] > 0.95
        assert r["ms_median"] > 0 and r["ms_p95"] >= r["ms_median"]


def test_run_one_rule_only():
    rows = bench_tracker.run([3], frames=25, clutter=0, seed=0, assignments=["max_matches"])
    assert len(rows) == 4 and {r["assignment"] for r in rows} == {"max_matches"}
