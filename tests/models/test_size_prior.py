"""maritime_sod.models.size_prior: metric size gate of detections."""
import math

import pytest
import torch

from maritime_sod.models.size_prior import DEFAULT_SIZE_RANGES_M, SizePrior, derive_size_ranges, long_side_m


def _boxes(*wh):
    return torch.tensor([[0.0, 0.0, float(w), float(h)] for w, h in wh]).reshape(-1, 4)


def test_long_side_in_metres_float_and_per_box_gsd():
    b = _boxes((10, 4), (3, 30))
    assert long_side_m(b, 0.1).tolist() == pytest.approx([1.0, 3.0])
    assert long_side_m(b, torch.tensor([0.1, 0.5])).tolist() == pytest.approx([1.0, 15.0])
    assert long_side_m(torch.zeros(0, 4), 0.1).shape == (0,)


def test_keep_mask_by_class_range():
    prior = SizePrior(ranges={1: (0.5, 2.0), "boat": (3.0, 20.0)})
    # swimmer 1.0 m ok, swimmer 5 m too long, boat 1 m too short, boat 10 m ok, class 5 (no range) always kept
    boxes = _boxes((10, 5), (50, 5), (10, 10), (100, 40), (500, 500))
    labels = torch.tensor([1, 1, 2, 2, 5])
    assert prior.keep_mask(boxes, labels, 0.1).tolist() == [True, False, False, True, True]
    # bounds are inclusive: exactly 0.5 m and 2.0 m are kept
    assert prior.keep_mask(_boxes((5, 1), (20, 1)), torch.tensor([1, 1]), 0.1).tolist() == [True, True]


def test_weights_fall_off_outside_the_range():
    prior = SizePrior(ranges={1: (0.5, 2.0)}, mode="weight", soft_sigma=0.25)
    w = prior.weights(_boxes((10, 1), (40, 1), (2.5, 1)), torch.tensor([1, 1, 1]), 0.1)  # 1 m, 4 m, 0.25 m
    # 4 m is 2x the bound: d = ln 2 -> exp(-0.5 (ln 2 / 0.25)^2); 0.25 m is half the low bound: the same
    expected = math.exp(-0.5 * (math.log(2) / 0.25) ** 2)
    assert w.tolist() == pytest.approx([1.0, expected, expected], rel=1e-5)


def test_apply_drop_and_weight_keep_extra_keys():
    pred = {"boxes": _boxes((10, 5), (80, 5)), "scores": torch.tensor([0.9, 0.8]), "labels": torch.tensor([1, 1]),
            "class_scores": torch.tensor([[0.1, 0.9], [0.2, 0.8]]), "note": "x"}
    dropped = SizePrior(ranges={1: (0.5, 2.0)}).apply(pred, 0.1)
    assert dropped["boxes"].shape == (1, 4) and dropped["class_scores"].tolist()[0] == pytest.approx([0.1, 0.9])
    assert dropped["note"] == "x"
    weighted = SizePrior(ranges={1: (0.5, 2.0)}, mode="weight").apply(pred, 0.1)
    assert weighted["boxes"].shape == (2, 4) and weighted["scores"][0] == pytest.approx(0.9)
    assert weighted["scores"][1] < 1e-3  # 8 m swimmer: 4x too long


@pytest.mark.parametrize("ranges, match", [
    ({1: (2.0, 1.0)}, r"ranges\[1\]: expected low_m <= high_m, got \(2.0, 1.0\)"),
    ({1: (-1.0, 1.0)}, r"ranges\[1\]: expected 0 <= low_m < high_m"),
    ({1: (float("nan"), 1.0)}, r"ranges\[1\]: expected finite metres"),
    ({1: (1.0,)}, r"ranges\[1\]: expected a pair"),
    ({"whale": (1.0, 2.0)}, r"ranges: expected class ids"),
])
def test_bad_ranges_raise(ranges, match):
    with pytest.raises(ValueError, match=match):
        SizePrior(ranges=ranges)


def test_bad_gsd_and_mode_raise():
    prior = SizePrior()
    b, l = _boxes((10, 5)), torch.tensor([1])
    for bad in (0.0, -0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="gsd: expected positive finite metres per pixel"):
            prior.keep_mask(b, l, bad)
    with pytest.raises(ValueError, match="gsd: expected positive finite"):
        prior.keep_mask(b, l, torch.tensor([0.0]))
    # NaN in a per-box tensor: unknown GSD (above the horizon), the box is kept with weight 1
    b2, l2 = _boxes((10, 5), (5000, 5)), torch.tensor([1, 1])
    assert prior.keep_mask(b2, l2, torch.tensor([float("nan"), 0.1])).tolist() == [True, False]
    assert SizePrior(mode="weight").weights(b2, l2, torch.tensor([float("nan"), float("nan")])).tolist() == [1, 1]
    with pytest.raises(ValueError, match=r"gsd: expected a float or a Tensor\[1\]"):
        prior.keep_mask(b, l, torch.tensor([0.1, 0.2]))
    with pytest.raises(ValueError, match="mode: expected 'drop' or 'weight'"):
        SizePrior(mode="soft")


def test_empty_predictions():
    out = SizePrior().apply({"boxes": torch.zeros(0, 4), "scores": torch.zeros(0),
                             "labels": torch.zeros(0, dtype=torch.int64)}, 0.05)
    assert out["boxes"].shape == (0, 4)


def test_derive_size_ranges_percentiles_and_margin():
    # 1..101 m in 1 m steps: 25th / 75th percentiles are 26 and 76 -> (26 / 2, 76 * 2) = (13, 152 -> 160)
    ranges = derive_size_ranges({1: [float(v) for v in range(1, 102)]}, quantiles=(25, 75), margin=2.0, floors={},
                                ceilings={})
    assert ranges == {1: (13.0, 160.0)}
    # zeros and NaN are not sizes: left out
    assert derive_size_ranges({1: [0.0, float("nan"), 2.0, 40.0]}, quantiles=(0, 100), margin=2.0,
                              floors={}, ceilings={}) == {1: (1.0, 80.0)}
    # rounded outward to two significant digits: 1.234 / 1 -> 1.2, 5.678 -> 5.7
    assert derive_size_ranges({2: [1.234, 5.678]}, quantiles=(0, 100), margin=1.0) == {2: (1.2, 5.7)}
    with pytest.raises(ValueError, match="quantiles"):
        derive_size_ranges({1: [1.0]}, quantiles=(50, 10))
    with pytest.raises(ValueError, match=r"floors\[1\]: expected a positive number of metres, got -0.2"):
        derive_size_ranges({1: [1.0]}, floors={1: -0.2})
    with pytest.raises(ValueError, match=r"ceilings\[4\]: expected a positive number of metres, got nan"):
        derive_size_ranges({4: [1.0]}, ceilings={4: float("nan")})
    with pytest.raises(ValueError, match=r"ceilings\[4\]: expected a positive number of metres, got True"):
        derive_size_ranges({4: [1.0]}, ceilings={4: True})
    with pytest.raises(ValueError, match="margin"):
        derive_size_ranges({1: [1.0]}, margin=0.5)


def test_derive_size_ranges_physical_floor_lowers_only_the_low_end():
    sides = {1: [float(v) for v in range(1, 102)], 2: [float(v) for v in range(1, 102)]}
    # class 1: min(26, 10) / 2 = 5; a floor above the percentile changes nothing (class 2: 26 / 2 = 13)
    assert derive_size_ranges(sides, quantiles=(25, 75), margin=2.0, floors={1: 10.0, 2: 30.0}) == {
        1: (5.0, 160.0), 2: (13.0, 160.0)}
    # the default floor: a swimmer's head, 0.2 m / 1.5 = 0.133 -> 0.13 (rounded down)
    assert derive_size_ranges({1: [0.5, 1.0, 2.0]}, quantiles=(0, 100), margin=1.5) == {1: (0.13, 3.0)}


def test_derive_size_ranges_physical_ceiling_raises_only_the_high_end():
    sides = {4: [float(v) for v in range(1, 102)], 5: [float(v) for v in range(1, 102)]}
    # class 4: max(76, 100) * 2 = 200; a ceiling below the percentile changes nothing (class 5: 76 * 2 = 152 -> 160)
    assert derive_size_ranges(sides, quantiles=(25, 75), margin=2.0, floors={}, ceilings={4: 100.0, 5: 50.0}) == {
        4: (13.0, 200.0), 5: (13.0, 160.0)}
    # the default ceiling: a 25-person life raft, 4.0 m * 1.5 = 6.0 m, above ring buoys of 0.75-0.9 m * 1.5
    assert derive_size_ranges({4: [0.75, 0.8, 0.9]}, quantiles=(0, 100), margin=1.5) == {4: (0.5, 6.0)}
    # floor and ceiling together on one class
    assert derive_size_ranges({4: [2.0, 3.0]}, quantiles=(0, 100), margin=1.0, floors={4: 1.0},
                              ceilings={4: 5.0}) == {4: (1.0, 5.0)}


def test_default_prior_keeps_a_25_person_life_raft():
    # a round raft 4.0 m across (9.3 m^2 of floor at the LSA Code's 0.372 m^2 per person, plus its tubes), at nadir
    # from 40 m (GSD 0.02 m/px): a 200 x 200 px box, kept as a life-saving appliance; the old 2.1 m end dropped it
    box = torch.tensor([[500.0, 500.0, 700.0, 700.0]])
    assert SizePrior().keep_mask(box, torch.tensor([4]), 0.02).tolist() == [True]
    assert SizePrior(ranges={**DEFAULT_SIZE_RANGES_M, 4: (0.32, 2.1)}).keep_mask(
        box, torch.tensor([4]), 0.02).tolist() == [False]


@pytest.mark.parametrize("altitude", [20.0, 60.0, 100.0])
def test_default_prior_keeps_a_head_only_swimmer(altitude):
    # an adult head, 0.2 x 0.16 m, seen at nadir: box = size / GSD pixels; the prior keeps it as a swimmer
    gsd = 0.0005 * altitude
    box = torch.tensor([[100.0, 100.0, 100.0 + 0.2 / gsd, 100.0 + 0.16 / gsd]])
    assert SizePrior().keep_mask(box, torch.tensor([1]), gsd).tolist() == [True]
    # ... but not as a boat (at least 1.6 m)
    assert SizePrior().keep_mask(box, torch.tensor([2]), gsd).tolist() == [False]


def test_frame_box_gsd_nadir_equals_thesis_formula_and_pitch_conventions():
    from maritime_sod.models.size_prior import dji_pitch, frame_box_gsd
    from maritime_sod.tiling.camera import get_camera

    cam = get_camera("dji_mavic_4k")
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [3000.0, 2000.0, 3010.0, 2010.0]])
    expected = 2 * 50.0 * math.tan(math.radians(65.0 / 2)) / 3840  # Eq. 2.1 at 50 m
    for pitch in (None, 90.0, -90.0):  # no pitch, SeaDronesSee's +90 and DJI's -90 all mean nadir
        assert frame_box_gsd(boxes, 2160, 3840, cam, 50.0, pitch).tolist() == pytest.approx([expected] * 2)
    # oblique: farther (upper) boxes see more metres per pixel
    g = frame_box_gsd(torch.tensor([[1900.0, 100.0, 1940.0, 140.0], [1900.0, 2000.0, 1940.0, 2040.0]]), 2160, 3840,
                      cam, 50.0, 45.0)
    assert float(g[0]) > float(g[1]) > 0
    assert dji_pitch(30.0) == -30.0 and dji_pitch(-30.0) == -30.0
    with pytest.raises(ValueError, match="gimbal_pitch: expected degrees in"):
        dji_pitch(120.0)


def test_default_prior_rejects_at_most_one_percent_of_real_boxes(fixtures_dir):
    """Every real SeaDronesSee val box of an image with an altitude (CC0 fixture): at most 1 % rejected; and the
    defaults are what the documented derivation gives on these boxes."""
    import json

    from maritime_sod.data.coco import read_altitude, read_gimbal_pitch, read_source
    from maritime_sod.models.size_prior import DEFAULT_SIZE_RANGES_M, frame_box_gsd
    from maritime_sod.tiling.camera import camera_for_image

    coco = json.loads((fixtures_dir / "seadronessee" / "instances_val.json").read_text())
    by_image: dict = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    prior = SizePrior()
    total = rejected = 0
    sides: dict = {}
    for im in coco["images"]:
        alt, anns = read_altitude(im), by_image.get(im["id"], [])
        cam = camera_for_image(im["width"], im["height"], read_source(im))
        if alt is None or cam is None or not anns:
            continue
        xywh = torch.tensor([a["bbox"] for a in anns], dtype=torch.float64)
        boxes = torch.cat([xywh[:, :2], xywh[:, :2] + xywh[:, 2:]], dim=1)
        labels = torch.tensor([a["category_id"] for a in anns])
        gsd = frame_box_gsd(boxes, im["height"], im["width"], cam, alt, read_gimbal_pitch(im))
        keep = prior.keep_mask(boxes, labels, gsd)
        total += len(anns)
        rejected += int((~keep).sum())
        for c, length in zip(labels.tolist(), long_side_m(boxes, gsd).tolist()):
            sides.setdefault(c, []).append(length)
    assert total > 6000
    assert rejected / total <= 0.01, (rejected, total)
    assert derive_size_ranges(sides) == DEFAULT_SIZE_RANGES_M


def test_default_prior_admits_every_object_the_renderer_draws():
    """The long side (metres) of the axis-aligned box of each annotated shape, at a random heading, for 1,500 random
    objects per class: inside the default range. With the annotations' 0.28 m floor, heads of 0.23 m failed; with
    their 2.1 m high end for life-saving appliances, the largest rafts failed."""
    import numpy as np

    from maritime_sod.data.synthetic.objects import build_object
    from maritime_sod.models.size_prior import DEFAULT_SIZE_RANGES_M

    rng = np.random.default_rng(0)
    for cid in (1, 2, 3, 4, 5):
        lo, hi = DEFAULT_SIZE_RANGES_M[cid]
        for _ in range(1500):
            spec = build_object(cid, rng)
            pts = np.concatenate([c for p in spec.parts if p.in_mask for c in p.contours])
            a = rng.uniform(0.0, np.pi)
            rot = pts @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
            long_side = float((rot.max(0) - rot.min(0)).max())
            assert lo <= long_side <= hi, (cid, spec.kind, long_side, (lo, hi))
