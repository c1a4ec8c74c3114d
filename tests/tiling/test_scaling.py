"""Tests for maritime_sod.tiling.scaling: DSS v1/v2 bins (thesis Table 3.2), formula ladder, resize and boxes."""
import math

import pytest
import torch
import torch.nn.functional as F

from maritime_sod.tiling import scaling as sc
from maritime_sod.tiling.camera import Camera, get_camera
from maritime_sod.tiling.scaling import (
    AltitudeBins,
    DSSPolicy,
    FormulaScalePolicy,
    ScalePolicy,
    dss_policy,
    register_dss_table,
    resize_image,
    scale_boxes,
    tile_ladder_width,
    unscale_boxes,
)

MAVIC = (2160, 3840)  # (height, width)
MULTI = (933, 1231)  # a real SeaDronesSee multispectral frame size
TRINITY = (3632, 5456)
TRINITY_PORTRAIT = (5456, 3632)
@pytest.fixture
def clean_registries(monkeypatch):
    monkeypatch.setattr(sc, "DSS_TABLES", sc.DSS_TABLES.copy())
    monkeypatch.setattr(sc, "SCALE_POLICIES", sc.SCALE_POLICIES.copy())


def wh(size):
    """(h, w) -> (w, h), the thesis's notation."""
    return size[1], size[0]


# ------------------------------------------------------------------------------------------------ DSS v1 / v2

# Thesis Table 3.2 (section 3.4); bins are [low, high): an altitude equal to an edge belongs to the upper bin.
MAVIC_V1 = [
    (0.5, (640, 360)),
    (49.999, (640, 360)),
    (50.0, (1152, 648)),
    (89.999, (1152, 648)),
    (90.0, (1664, 936)),
    (109.99, (1664, 936)),
    (110.0, (2176, 1224)),
    (129.99, (2176, 1224)),
    (130.0, (2688, 1512)),
    (149.999, (2688, 1512)),
    (150.0, (3840, 2160)),
    (400.0, (3840, 2160)),
]
MAVIC_V2 = [
    (5.0, (640, 360)),
    (29.999, (640, 360)),
    (30.0, (1152, 648)),
    (59.999, (1152, 648)),
    (60.0, (1664, 936)),
    (89.999, (1664, 936)),
    (90.0, (2176, 1224)),
    (119.999, (2176, 1224)),
    (120.0, (2688, 1512)),
    (149.999, (2688, 1512)),
    (150.0, (3840, 2160)),
]
MULTI_V1 = [(20.0, (640, 480)), (49.99, (640, 480)), (50.0, (1152, 864)), (149.9, (1152, 864)), (150.0, (1664, 1248)),
            (259.0, (1664, 1248))]
MULTI_V2 = [(20.0, (1152, 864)), (149.99, (1152, 864)), (150.0, (1664, 1248)), (259.0, (1664, 1248))]


@pytest.mark.parametrize(
    "policy, cases",
    [("dss_v1", MAVIC_V1), ("dss_v2", MAVIC_V2)],
)
def test_dss_mavic_every_bin_and_edge(policy, cases):
    p = dss_policy(policy)
    for altitude, expected in cases:
        assert wh(p.target_size(*MAVIC, altitude_m=altitude)) == expected, altitude
        # same with the camera given explicitly (by name and by object)
        assert wh(p.target_size(*MAVIC, altitude_m=altitude, camera="dji_mavic_4k")) == expected
        assert wh(p.target_size(*MAVIC, altitude, get_camera("dji_mavic_4k"))) == expected


@pytest.mark.parametrize("policy, cases", [("dss_v1", MULTI_V1), ("dss_v2", MULTI_V2)])
def test_dss_multispectral_every_bin_and_edge(policy, cases):
    p = dss_policy(policy)
    for altitude, expected in cases:
        assert wh(p.target_size(*MULTI, altitude_m=altitude)) == expected, altitude


def test_dss_20mp_missing_altitude_and_portrait():
    v1, v2 = dss_policy("dss_v1"), dss_policy("dss_v2")
    assert wh(v1.target_size(*TRINITY)) == (3712, 2470)
    assert wh(v2.target_size(*TRINITY)) == (4224, 2816)
    assert wh(v1.target_size(*TRINITY_PORTRAIT)) == (2470, 3712)
    assert wh(v2.target_size(*TRINITY_PORTRAIT, camera="trinity_20mp")) == (2816, 4224)


def test_dss_20mp_with_altitude_uses_formula_ladder():
    v1 = dss_policy("dss_v1")
    # 200 m, 73°: p = floor(2 * 200 * tan(36.5°) * sqrt(80 / 0.48)) = 3821 -> 640 + 7 * 512 = 4224; h = 2812
    assert wh(v1.target_size(*TRINITY, altitude_m=200.0)) == (4224, 2812)
    assert v1.target_size(*TRINITY, altitude_m=200.0) == FormulaScalePolicy().target_size(*TRINITY, 200.0)
    # portrait: the FOV along the 3632 px width is the camera's vertical FOV (52.45°): p = 2591 -> 2688
    assert wh(v1.target_size(*TRINITY_PORTRAIT, altitude_m=200.0)) == (2688, 4038)
    # above ~300 m the ladder exceeds the native width: capped, unchanged
    assert v1.target_size(*TRINITY, altitude_m=400.0) == TRINITY


def test_dss_missing_altitude_mavic_and_multispectral_unchanged():
    for name in ("dss_v1", "dss_v2"):
        assert dss_policy(name).target_size(*MAVIC) == MAVIC
        assert dss_policy(name).target_size(*MULTI, None) == MULTI


def test_dss_cameras_without_bins_unchanged_fallback():
    v1 = dss_policy("dss_v1", fallback="unchanged")
    assert v1.target_size(1080, 1920, 20.0) == (1080, 1920)  # dji_m210_1080p: no bins in Table 3.2
    assert v1.target_size(1000, 1000, 20.0) == (1000, 1000)  # no camera at all
    # an M210 4K frame named explicitly is not the Mavic: no bins either
    assert v1.target_size(*MAVIC, 20.0, camera="dji_m210_4k") == MAVIC


def test_dss_cameras_without_bins_match_the_mavic_gsd():
    """Default fallback "gsd": the Mavic bin's GSD, reached with the other camera's FOV, snapped up the ladder."""
    ratio = math.tan(math.radians(57.12 / 2)) / math.tan(math.radians(65.0 / 2))  # M210 vs Mavic: 0.8544
    v2 = dss_policy("dss_v2")
    # M210 4K at 45 m: Mavic bin [30, 60) is 1152 px -> 1152 * 0.8544 = 984.3 -> ladder 1152 (640 + 512)
    assert 1152 * ratio == pytest.approx(984.3, abs=0.1)
    assert v2.target_size(*MAVIC, 45.0, camera="dji_m210_4k") == (648, 1152)
    # M210 4K at 100 m: bin [90, 120) is 2176 -> 1859.2 -> 2176; at 140 m: 2688 -> 2296.6 -> 2688
    assert v2.target_size(*MAVIC, 100.0, camera="dji_m210_4k") == (1224, 2176)
    assert v2.target_size(*MAVIC, 140.0, camera="dji_m210_4k") == (1512, 2688)
    # >= 150 m: the Mavic's native GSD, 3840 * 0.8544 = 3280.9 -> 3712 = 640 + 6 * 512
    assert v2.target_size(*MAVIC, 200.0, camera="dji_m210_4k") == (2088, 3712)
    # M210 1080p at 20 m: 640 * 0.8544 = 546.8 -> 640; guessed from the 1920x1080 size
    assert v2.target_size(1080, 1920, 20.0) == (360, 640)
    # M210 1080p at 100 m: 1859.2 -> 2176 > 1920 native: unchanged (never upscaled)
    assert v2.target_size(1080, 1920, 100.0) == (1080, 1920)
    # M210 1080p at 70 m: bin [60, 90) is 1664 -> 1421.7 -> 1664 x 936, which is 3 x 2 = 6 tiles of 640 px at 20 %
    # overlap (128 px); the native 1920 x 1080 is 4 x 2 fixed tiles, or 3 x 2 tiles fitted up to 800 px (3 * 800 -
    # 2 * 128 = 2144 >= 1920): with the default tile fitting no tile is saved, so the native size is kept
    assert v2.target_size(1080, 1920, 70.0) == (1080, 1920)
    assert dss_policy("dss_v2", max_stretch=0.0).target_size(1080, 1920, 70.0) == (936, 1664)  # 6 < 8 tiles
    with pytest.raises(ValueError, match=r"max_stretch: expected a number in \[0, 1\], got -0.5"):
        dss_policy("dss_v2", max_stretch=-0.5)
    # no altitude, or no camera: unchanged; the Mavic keeps the thesis's exact bins
    assert v2.target_size(*MAVIC, None, camera="dji_m210_4k") == MAVIC
    assert v2.target_size(1000, 1000, 20.0) == (1000, 1000)
    assert v2.target_size(*MAVIC, 45.0) == (648, 1152)
    with pytest.raises(ValueError, match="reference: expected a camera preset name, got 'nope'"):
        dss_policy("dss_v2", reference="nope")
    # a reference camera without bins in the table: nothing to match, unchanged
    assert dss_policy("dss_v2", reference="dji_m210_4k").target_size(1080, 1920, 20.0) == (1080, 1920)


def test_dss_cameras_without_bins_formula_fallback():
    f = dss_policy("dss_v1", fallback="formula")
    # M210 at 20 m, 57.12°: p = floor(2 * 20 * tan(28.56°) * sqrt(80 / 0.48)) = 281 -> 640 x 360
    assert f.target_size(1080, 1920, 20.0) == (360, 640)
    assert f.target_size(1000, 1000, 20.0) == (1000, 1000)  # unknown camera: still unchanged
    g = dss_policy("dss_v2", fallback="formula", formula={"tile_size": 512, "overlap": 0.25})
    assert g.target_size(1080, 1920, 20.0) == (288, 512)


def test_dss_landscape_camera_given_for_portrait_image_is_rotated():
    p = dss_policy("dss_v1")
    assert p.target_size(*TRINITY_PORTRAIT, 200.0, camera="trinity_20mp") == p.target_size(*TRINITY_PORTRAIT, 200.0)


def test_register_dss_table(clean_registries):
    register_dss_table(
        "my_dss",
        {"dji_mavic_4k": AltitudeBins(edges=(40.0,), sizes=((1152, 648), "unchanged"), missing=(640, 360))},
    )
    p = sc.dss_policy("my_dss")
    assert isinstance(p, DSSPolicy)
    assert p.target_size(*MAVIC, 39.0) == (648, 1152)
    assert p.target_size(*MAVIC, 40.0) == MAVIC
    assert p.target_size(*MAVIC) == (360, 640)
    assert p.target_size(1080, 1920, 10.0) == (648, 1152)  # M210 1080p: the 1152 bin's GSD, 1152 * 0.8544 -> 1152
    with pytest.raises(ValueError, match="already exists|exists"):
        register_dss_table("dss_v1", {})


def test_dss_tables_are_data():
    bins = sc.DSS_TABLES["dss_v1"]["dji_mavic_4k"]
    assert bins.edges == (50.0, 90.0, 110.0, 130.0, 150.0)
    assert bins.sizes[-1] == "unchanged" and bins.missing == "unchanged"
    assert sc.DSS_TABLES["dss_v2"]["dji_mavic_4k"].lookup(30.0) == (1152, 648)
    assert sc.DSS_TABLES["dss_v2"]["trinity_20mp"].lookup(None) == (4224, 2816)


# ------------------------------------------------------------------------------------------------ formula ladder


def test_tile_ladder_width():
    assert [tile_ladder_width(p) for p in (0, 1, 640, 641, 1152, 1153, 1664, 1665)] == [
        640, 640, 640, 1152, 1152, 1664, 1664, 2176,
    ]
    assert tile_ladder_width(641, overlap=128) == 1152  # overlap in pixels
    assert tile_ladder_width(641, overlap=0.0) == 1280
    assert tile_ladder_width(641, tile_size=512, overlap=0.2) == 922  # overlap_px = floor(102.4) = 102, step 410
    assert tile_ladder_width(1, tile_size=1, overlap=0.5) == 1
    assert tile_ladder_width(700, tile_size=(320, 640), overlap=(0.5, 0.25)) == 1120  # tile_w 640, step 480


def test_formula_ladder_rungs_mavic():
    f = FormulaScalePolicy()
    mavic = get_camera("dji_mavic_4k")
    assert f.target_size(*MAVIC, 10.0) == (360, 640)  # p = 164
    for rung in (640, 1152, 1664, 2176):
        h_star = mavic.max_altitude(image_width=rung)  # p(h*) = rung exactly
        assert wh(f.target_size(*MAVIC, h_star * 0.999)) == (rung, rung * 9 // 16)
        # just above: p = rung + 1 -> next rung
        assert wh(f.target_size(*MAVIC, h_star * (rung + 1.5) / rung)) == (rung + 512, (rung + 512) * 9 // 16)


def test_formula_width_for_is_ladder_of_min_resolution():
    f = FormulaScalePolicy()
    cam = get_camera("trinity_multispectral")
    for h in (10.0, 33.3, 100.0, 250.0):
        w = f.width_for(h, cam)
        p = cam.min_resolution(h)
        assert (w - 640) % 512 == 0 and w >= p and (w == 640 or w - 512 < p)


def test_formula_upscale_capped_or_allowed():
    assert FormulaScalePolicy().target_size(*MAVIC, 300.0) == MAVIC  # p = 4934 > 3840: capped, native returned
    # allowed: 4934 -> 640 + 9 * 512 = 5248, height 5248 * 9 / 16 = 2952
    assert FormulaScalePolicy(allow_upscale=True).target_size(*MAVIC, 300.0) == (2952, 5248)
    # multispectral at 250 m, 50°: p = 3010 -> 3200 wide, height round(3200 * 933 / 1231) = 2425
    assert dss_policy("formula", allow_upscale=True).target_size(*MULTI, 250.0) == (2425, 3200)
    assert dss_policy("formula").target_size(*MULTI, 250.0) == MULTI


def test_formula_min_max_and_missing_options():
    assert FormulaScalePolicy(max_size=1000).target_size(*MAVIC, 100.0) == (563, 1000)  # 562.5 rounds up
    assert FormulaScalePolicy(min_size=1152).target_size(*MAVIC, 10.0) == (648, 1152)
    assert FormulaScalePolicy().target_size(*MAVIC) == MAVIC
    assert FormulaScalePolicy(missing_altitude=1152).target_size(*MAVIC) == (648, 1152)
    with pytest.raises(ValueError, match="altitude_m: .*got None"):
        FormulaScalePolicy(missing_altitude="error").target_size(*MAVIC)
    assert FormulaScalePolicy().target_size(1000, 1000, 50.0) == (1000, 1000)
    with pytest.raises(ValueError, match="camera: .*1000x1000"):
        FormulaScalePolicy(missing_camera="error").target_size(1000, 1000, 50.0)
    custom = Camera("wide", 1000, 1000, 120.0)
    # 10 m, 120°: p = floor(2 * 10 * tan(60°) * 12.9099) = 447 -> 640 x 640
    assert FormulaScalePolicy().target_size(1000, 1000, 10.0, camera=custom) == (640, 640)


def test_formula_object_and_rec_options():
    # rec 4x -> p doubles: at 30 m the Mavic asks 493 px (640); with rec=320, 986 -> 1152
    assert FormulaScalePolicy(rec_px2=320.0).target_size(*MAVIC, 30.0) == (648, 1152)
    assert FormulaScalePolicy(object_area_m2=0.12).target_size(*MAVIC, 30.0) == (648, 1152)


# --------------------------------------------------------------------------------------------- simple policies


def test_none_and_longest_side():
    assert dss_policy("none").target_size(*MAVIC, 20.0) == MAVIC
    ls = dss_policy("longest_side")
    assert ls.target_size(*MAVIC) == (360, 640)
    assert ls.target_size(*TRINITY_PORTRAIT) == (640, 426)  # 3632 * 640 / 5456 = 426.04
    assert ls.target_size(200, 300) == (427, 640)  # 426.67
    assert dss_policy("longest_side", size=640, allow_upscale=False).target_size(200, 300) == (200, 300)
    assert dss_policy("longest_side", size=1024).target_size(*MAVIC) == (576, 1024)
    assert ls.target_size(640, 640) == (640, 640)


def test_policy_call_resizes_image():
    img = torch.rand(3, 216, 384)
    out, scale = dss_policy("longest_side", size=96)(img)
    assert out.shape == (3, 54, 96)
    assert scale.tolist() == pytest.approx([54 / 216, 96 / 384])
    assert isinstance(dss_policy("dss_v1"), ScalePolicy)


# ------------------------------------------------------------------------------------------------------ resize


def test_resize_identity_returns_input():
    img = torch.rand(3, 20, 30)
    out, scale = resize_image(img, (20, 30))
    assert out is img
    assert scale.tolist() == [1.0, 1.0] and scale.dtype == torch.float32


def test_resize_scale_maps_boxes_exactly():
    img = torch.zeros(1, 100, 200)
    img[:, 20:60, 40:80] = 1.0  # a box x1=40, y1=20, x2=80, y2=60
    box = torch.tensor([[40.0, 20.0, 80.0, 60.0]])
    for size in ((50, 100), (37, 150), (250, 300)):
        out, scale = resize_image(img, size)
        mapped = scale_boxes(box, scale)
        sy, sx = size[0] / 100, size[1] / 200
        assert mapped[0].tolist() == pytest.approx([40 * sx, 20 * sy, 80 * sx, 60 * sy], rel=1e-6)
        # the resized content sits where the mapped box says: same centroid (pixel centres at i + 0.5), and the
        # mass scales by about sy * sx
        ys = torch.arange(size[0]) + 0.5
        xs = torch.arange(size[1]) + 0.5
        mass = out[0].sum()
        cx = (out[0].sum(0) * xs).sum() / mass
        cy = (out[0].sum(1) * ys).sum() / mass
        assert float(cx) == pytest.approx(float(mapped[0, 0] + mapped[0, 2]) / 2, abs=1e-3)
        assert float(cy) == pytest.approx(float(mapped[0, 1] + mapped[0, 3]) / 2, abs=1e-3)
        assert float(mass) == pytest.approx(40 * 40 * sy * sx, rel=1e-2)  # exact only for integer factors
        # the box maps back exactly
        assert unscale_boxes(mapped, scale)[0].tolist() == pytest.approx(box[0].tolist(), rel=1e-6)
        assert scale_boxes(mapped, 1 / scale)[0].tolist() == pytest.approx(box[0].tolist(), rel=1e-6)
    # integer factors map exactly in float32
    _, scale = resize_image(img, (50, 100))
    assert scale_boxes(box, scale).tolist() == [[20.0, 10.0, 40.0, 30.0]]
    assert unscale_boxes(scale_boxes(box, scale), scale).tolist() == box.tolist()


def test_resize_full_image_box_round_trip_random_sizes():
    g = torch.Generator().manual_seed(0)
    for _ in range(50):
        h, w, nh, nw = (int(v) for v in torch.randint(1, 300, (4,), generator=g))
        out, s = resize_image(torch.rand(1, h, w, generator=g), (nh, nw))
        assert out.shape == (1, nh, nw)
        assert s.tolist() == torch.tensor([nh / h, nw / w], dtype=torch.float32).tolist()
        full = torch.tensor([[0.0, 0.0, w, h]])
        to_new = scale_boxes(full, s)
        assert to_new[0].tolist() == pytest.approx([0, 0, nw, nh], rel=1e-6)
        assert unscale_boxes(to_new, s)[0].tolist() == pytest.approx([0, 0, w, h], rel=1e-6)


def test_resize_uses_antialias_when_shrinking_and_plain_bilinear_when_growing():
    g = torch.Generator().manual_seed(1)
    img = torch.rand(2, 3, 40, 60, generator=g)
    small, s = resize_image(img, (17, 23))
    ref = F.interpolate(img, size=(17, 23), mode="bilinear", align_corners=False, antialias=True)
    assert torch.equal(small, ref)
    big, _ = resize_image(img[0], (81, 130))
    ref = F.interpolate(img[:1], size=(81, 130), mode="bilinear", align_corners=False)[0]
    assert big.shape == (3, 81, 130) and torch.equal(big, ref)
    # a constant image stays constant either way
    const = torch.full((3, 33, 47), 0.25)
    for size in ((10, 11), (90, 100), (10, 100)):
        assert torch.allclose(resize_image(const, size)[0], torch.tensor(0.25))


def test_resize_empty_batch_and_dtypes():
    out, scale = resize_image(torch.zeros(0, 3, 10, 20), (5, 10))
    assert out.shape == (0, 3, 5, 10)
    assert scale.tolist() == [0.5, 0.5]
    out64, _ = resize_image(torch.rand(3, 10, 10, dtype=torch.float64), (5, 5))
    assert out64.dtype == torch.float64


def test_scale_boxes_forms_and_empty():
    boxes = torch.tensor([[10.0, 20.0, 30.0, 40.0]])
    assert scale_boxes(boxes, (0.5, 2.0)).tolist() == [[20.0, 10.0, 60.0, 20.0]]  # (sy, sx)
    assert scale_boxes(boxes, 0.5).tolist() == [[5.0, 10.0, 15.0, 20.0]]
    assert scale_boxes(boxes, torch.tensor([2.0, 4.0])).tolist() == [[40.0, 40.0, 120.0, 80.0]]
    empty = scale_boxes(torch.zeros(0, 4), torch.tensor([0.5, 0.5]))
    assert empty.shape == (0, 4)
    b64 = torch.tensor([[1.0, 1.0, 3.0, 3.0]], dtype=torch.float64)
    assert scale_boxes(b64, (1 / 3, 1 / 3)).dtype == torch.float64


def test_resize_device_parity(device):
    g = torch.Generator().manual_seed(2)
    img = torch.rand(3, 216, 384, generator=g)
    boxes = torch.tensor([[10.0, 20.0, 100.0, 200.0]])
    for size in ((54, 96), (400, 700)):
        out_cpu, s_cpu = resize_image(img, size)
        out_dev, s_dev = resize_image(img.to(device), size)
        assert out_dev.device.type == device.type and s_dev.device.type == device.type
        assert torch.allclose(out_dev.cpu(), out_cpu, atol=1e-5)
        assert torch.equal(s_dev.cpu(), s_cpu)
        assert torch.equal(scale_boxes(boxes.to(device), s_dev).cpu(), scale_boxes(boxes, s_cpu))
        u8 = (img * 255).round().to(torch.uint8)
        u_cpu, _ = resize_image(u8, size)
        u_dev, _ = resize_image(u8.to(device), size)  # through float32 on a GPU
        assert u_dev.dtype == torch.uint8 and int((u_dev.cpu().int() - u_cpu.int()).abs().max()) <= 1


# --------------------------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("bad", [0, -5.0, float("nan"), float("inf"), "50", torch.tensor(50.0)])
@pytest.mark.parametrize("name", ["none", "longest_side", "formula", "dss_v1", "dss_v2"])
def test_bad_altitude(name, bad):
    with pytest.raises(ValueError, match="altitude_m: expected a positive finite number"):
        dss_policy(name).target_size(*MAVIC, altitude_m=bad)


@pytest.mark.parametrize("h, w, arg", [(0, 10, "height"), (10, -1, "width"), (10.5, 10, "height"), (10, None, "width")])
def test_bad_image_size(h, w, arg):
    with pytest.raises(ValueError, match=rf"{arg}: expected a positive int"):
        dss_policy("dss_v1").target_size(h, w, 20.0)


def test_bad_policy_name_and_options():
    with pytest.raises(ValueError, match=r"name: expected one of \[.*'dss_v1'.*\], got 'dss_v3'"):
        dss_policy("dss_v3")
    with pytest.raises(ValueError, match=r"options: expected some of .*got \['tile'\]"):
        dss_policy("formula", tile=640)
    with pytest.raises(ValueError, match="options"):
        dss_policy("dss_v1", table="dss_v2")
    with pytest.raises(ValueError, match=r"table: expected one of"):
        DSSPolicy(table="nope")
    with pytest.raises(ValueError, match="fallback"):
        dss_policy("dss_v1", fallback="formulas")
    with pytest.raises(ValueError, match="camera: expected a Camera"):
        dss_policy("dss_v1").target_size(*MAVIC, 20.0, camera=3)
    with pytest.raises(ValueError, match="name: expected one of"):
        dss_policy("dss_v1").target_size(*MAVIC, 20.0, camera="no_such_camera")


@pytest.mark.parametrize(
    "options, match",
    [
        ({"overlap": 1.2}, r"overlap: expected a float in \[0, 1\), got 1.2"),
        ({"overlap": -0.1}, "overlap"),
        ({"overlap": 640}, r"overlap: expected pixels in \[0, 640\).*got 640"),
        ({"tile_size": 0}, r"tile_size: expected a positive int.*got 0"),
        ({"object_area_m2": 0.0}, "object_area_m2"),
        ({"rec_px2": float("nan")}, "rec_px2"),
        ({"allow_upscale": "yes"}, "allow_upscale"),
        ({"min_size": 2000, "max_size": 1000}, "max_size"),
        ({"min_size": -1}, "min_size"),
        ({"missing_altitude": "skip"}, "missing_altitude"),
        ({"missing_altitude": 0}, "missing_altitude"),
        ({"missing_camera": "guess"}, "missing_camera"),
    ],
)
def test_bad_formula_options(options, match):
    with pytest.raises(ValueError, match=match):
        dss_policy("formula", **options)


def test_bad_bins():
    with pytest.raises(ValueError, match="edges: expected strictly increasing"):
        AltitudeBins(edges=(50, 30), sizes=("unchanged",) * 3)
    with pytest.raises(ValueError, match=r"edges\[0\]"):
        AltitudeBins(edges=(-1,), sizes=("unchanged",) * 2)
    with pytest.raises(ValueError, match=r"sizes: expected 2 entries"):
        AltitudeBins(edges=(50,), sizes=((640, 360),))
    with pytest.raises(ValueError, match=r"sizes\[0\]: expected \(width, height\)"):
        AltitudeBins(sizes=((640, 0),))
    with pytest.raises(ValueError, match="missing"):
        AltitudeBins(missing="keep")
    with pytest.raises(ValueError, match="bins"):
        register_dss_table("x_table", {"dji_mavic_4k": {"edges": ()}})


@pytest.mark.parametrize("size", [(37, 61), (120, 90)])  # shrink (antialiased) and grow
def test_resize_uint8_matches_float_within_one_level(size):
    g = torch.Generator().manual_seed(7)
    img = (torch.rand(3, 60, 80, generator=g) * 255).round().to(torch.uint8)
    out, scale = resize_image(img, size)
    ref, ref_scale = resize_image(img.float() / 255.0, size)
    assert out.dtype == torch.uint8 and out.shape == (3, *size)
    assert torch.equal(scale, ref_scale)
    assert int((out.float() - (ref * 255.0).round()).abs().max()) <= 1
    same, _ = resize_image(img, (60, 80))
    assert same is img


@pytest.mark.parametrize("size", [(23, 41), (60, 80), (90, 150)])  # shrink, same, grow
def test_resize_uint8_is_the_same_on_channels_last_memory(size):
    g = torch.Generator().manual_seed(11)
    img = (torch.rand(3, 60, 80, generator=g) * 255).round().to(torch.uint8)
    cl = img.permute(1, 2, 0).contiguous().permute(2, 0, 1)  # as load_image returns a colour file
    assert not cl.is_contiguous()
    out, scale = resize_image(cl, size)
    ref, ref_scale = resize_image(img, size)
    assert torch.equal(out, ref) and torch.equal(scale, ref_scale)


def test_bad_resize_and_boxes():
    img = torch.rand(3, 10, 10)
    with pytest.raises(ValueError, match=r"image: expected a floating-point or uint8 tensor .*int16"):
        resize_image(torch.zeros(3, 10, 10, dtype=torch.int16), (5, 5))
    with pytest.raises(ValueError, match=r"image: expected a Tensor\[C, H, W\] or \[B, C, H, W\], got .*\(10, 10\)"):
        resize_image(torch.rand(10, 10), (5, 5))
    with pytest.raises(ValueError, match=r"size\[1\]: expected a positive int, got 0"):
        resize_image(img, (5, 0))
    with pytest.raises(ValueError, match="size: expected"):
        resize_image(img, 5)
    with pytest.raises(ValueError, match="image: expected a non-empty"):
        resize_image(torch.rand(3, 0, 10), (5, 5))
    boxes = torch.tensor([[0.0, 0.0, 1.0, 1.0]])
    with pytest.raises(ValueError, match="scale: expected positive finite factors"):
        scale_boxes(boxes, torch.tensor([1.0, -1.0]))
    with pytest.raises(ValueError, match="scale"):
        scale_boxes(boxes, (1.0, 0.0))
    with pytest.raises(ValueError, match="scale"):
        scale_boxes(boxes, torch.ones(3))
    with pytest.raises(ValueError, match="boxes"):
        scale_boxes(torch.tensor([[5.0, 0.0, 1.0, 1.0]]), 2.0)
    with pytest.raises(ValueError, match="boxes"):
        unscale_boxes(torch.zeros(3, 5), 2.0)


# ----------------------------------------------------------------------------------------------- target_sizes


def test_target_sizes_per_image():
    # dss_v2, Mavic 4K: 45 m is in [30, 60) -> 1152x648; no altitude -> unchanged; 200 m (>= 150) -> unchanged
    sizes = sc.target_sizes("dss_v2", [(2160, 3840)] * 3, altitudes=[45.0, None, 200.0])
    assert sizes == [(648, 1152), (2160, 3840), (2160, 3840)]
    # the multispectral camera given per image: [0, 150) -> 1152x864 (upscaled, as the thesis does)
    assert sc.target_sizes(sc.dss_policy("dss_v2"), [(930, 1230)], [60.0], ["trinity_multispectral"]) == [(864, 1152)]
    assert sc.target_sizes("none", []) == []


def test_target_sizes_errors():
    with pytest.raises(ValueError, match=r"altitudes: expected 2 values \(one per image\), got 1"):
        sc.target_sizes("dss_v2", [(10, 10)] * 2, altitudes=[1.0])
    with pytest.raises(ValueError, match=r"cameras: expected 1 cameras \(one per image\), got 2"):
        sc.target_sizes("dss_v2", [(10, 10)], cameras=[None, None])
    with pytest.raises(ValueError, match=r"name: expected one of \[.*\], got 'dss_v9'"):
        sc.target_sizes("dss_v9", [(10, 10)])
