"""maritime_sod.models.two_stage: ROI proposals -> DSS-scaled crops -> detector, with stand-in stages."""
import pytest
import torch

from maritime_sod.models import AltitudeAwareDetector, SlicedDetector
from maritime_sod.models.two_stage import (PROPOSERS, TwoStageDetector, get_proposer, merge_rois, plan_crops,
                                           register_proposer)
from maritime_sod.tiling import count_tiles, dss_policy, tile_grid

from .stubs import BrightBoxModel, FixedBoxModel


class FixedProposer:
    """Stand-in first stage: the same ROIs (original pixels) for image i on every call; counts calls."""

    def __init__(self, rois_per_image):
        self.rois = [torch.tensor(r, dtype=torch.float32).reshape(-1, 4) for r in rois_per_image]
        self.calls = 0

    def __call__(self, images):
        self.calls += 1
        return [{"boxes": r.clone(), "scores": torch.linspace(1.0, 0.5, r.shape[0]), "heatmap": None}
                for r in self.rois]


def _rect_image(h, w, *rects):
    img = torch.zeros(3, h, w)
    for x1, y1, x2, y2 in rects:
        img[:, y1:y2, x1:x2] = 1.0
    return img


NONE = dss_policy("none")


# ---------------------------------------------------------------------------------------------------------------
# merge_rois / plan_crops
# ---------------------------------------------------------------------------------------------------------------


def test_merge_rois_unions_overlaps_until_stable_and_keeps_touching_boxes_apart():
    # A and B overlap -> union [0, 0, 100, 100], which overlaps C although neither A nor B does; D only touches.
    boxes = torch.tensor([[0.0, 0, 10, 100], [0, 0, 100, 10], [50, 50, 60, 60], [100, 0, 120, 20]])
    merged, scores = merge_rois(boxes, torch.tensor([0.2, 0.9, 0.5, 0.1]))
    assert merged.tolist() == [[0.0, 0.0, 100.0, 100.0], [100.0, 0.0, 120.0, 20.0]]
    assert scores.tolist() == pytest.approx([0.9, 0.1])
    empty, s = merge_rois(torch.zeros(0, 4))
    assert empty.shape == (0, 4) and s.shape == (0,)


def test_merge_rois_raster_path_for_many_regions_matches_the_exact_merge():
    g = torch.Generator().manual_seed(1)
    # 600 boxes on a 24-px lattice, 6..20 or 28..42 px wide: boxes that do not overlap are >= 4 px (one cell) apart
    xy = torch.randint(0, 60, (600, 2), generator=g).float() * 24
    wh = torch.randint(6, 21, (600, 2), generator=g).float()
    wh = torch.where(torch.rand(600, 2, generator=g) < 0.3, wh + 22, wh)  # 28..42
    boxes = torch.cat([xy, xy + wh], 1)
    scores = torch.rand(600, generator=g)
    fast, fs = merge_rois(boxes, scores, max_exact=256, cell=4)
    exact, es = merge_rois(boxes, scores, max_exact=10_000)
    key = lambda b: sorted(map(tuple, b.tolist()))  # noqa: E731
    assert key(fast) == key(exact)
    assert sorted(fs.tolist()) == pytest.approx(sorted(es.tolist()))
    from maritime_sod.tiling import box_iou
    iou = box_iou(fast, fast)
    assert (iou - torch.eye(len(fast))).abs().max() == 0  # pairwise disjoint
    inside = ((boxes[:, None, :2] >= fast[None, :, :2]) & (boxes[:, None, 2:] <= fast[None, :, 2:])).all(2)
    assert inside.any(1).all()


def test_plan_crops_centres_a_small_roi_and_shifts_it_inside_the_frame():
    win = plan_crops(torch.tensor([[500.0, 300.0, 600.0, 340.0]]), 1000, 1500, 640)
    # centred: x 550 - 320 = 230, y 320 - 320 = 0
    assert win.tolist() == [[230, 0, 870, 640]]
    # touching the bottom-right border: shifted back inside
    win = plan_crops(torch.tensor([[1450.0, 960.0, 1500.0, 1000.0]]), 1000, 1500, 640)
    assert win.tolist() == [[860, 360, 1500, 1000]]
    # frame smaller than a crop: starts at 0, padded beyond
    win = plan_crops(torch.tensor([[10.0, 10.0, 50.0, 50.0]]), 300, 400, 640)
    assert win.tolist() == [[0, 0, 640, 640]]
    assert plan_crops(torch.zeros(0, 4), 300, 400).shape == (0, 4)


def test_plan_crops_packs_close_small_rois_into_one_crop():
    rois = torch.tensor([[100.0, 100, 150, 150], [500, 400, 560, 450], [300, 200, 320, 230], [1400, 900, 1450, 950]])
    win = plan_crops(rois, 1000, 1500, 640)
    assert win.shape == (2, 4)
    inside = ((rois[:, None, :2] >= win[None, :, :2]) & (rois[:, None, 2:] <= win[None, :, 2:])).all(2)
    assert inside.any(1).all()
    assert inside[:3].all(0).any()  # the three close ones share one crop


def test_plan_crops_tiles_an_roi_larger_than_a_crop():
    roi = torch.tensor([[68.0, 68.0, 1332.0, 432.0]])  # 1264 x 364
    win = plan_crops(roi, 1000, 1500, 640, overlap=0.2)
    grid = tile_grid(364, 1264, 640, 0.2)
    assert win[:, 0].tolist() == (grid[:, 0] + 68).tolist()  # a grid along the long side
    # the short side is centred on the ROI: 68 + (364 - 640) // 2 = -70 -> shifted to 0
    assert win[:, 1].tolist() == [0] * grid.shape[0]
    assert ((win[:, 2:] - win[:, :2]) == 640).all()


def test_plan_crops_cover_every_roi_on_random_inputs():
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        h, w = int(torch.randint(200, 1200, (), generator=g)), int(torch.randint(200, 1600, (), generator=g))
        k = int(torch.randint(1, 15, (), generator=g))
        xy = torch.rand(k, 2, generator=g) * torch.tensor([w, h])
        wh = torch.rand(k, 2, generator=g) ** 3 * torch.tensor([w, h]) * 0.8 + 1
        rois = torch.cat([xy, torch.minimum(xy + wh, torch.tensor([w, h]).float())], 1)
        rois, scores = merge_rois(rois)
        win = plan_crops(rois, h, w, 256, scores)
        assert ((win[:, 2:] - win[:, :2]) == 256).all()
        assert (win[:, :2] >= 0).all()
        if w >= 256:
            assert (win[:, 2] <= w).all()
        if h >= 256:
            assert (win[:, 3] <= h).all()
        covered = torch.zeros(h, w, dtype=torch.bool)
        for x1, y1, x2, y2 in win.tolist():
            covered[y1:y2, x1:x2] = True
        for x1, y1, x2, y2 in rois.tolist():
            x1, y1, x2, y2 = int(x1), int(y1), min(int(x2 + 0.999), w), min(int(y2 + 0.999), h)
            assert covered[y1:y2, x1:x2].all()
            if x2 - x1 <= 256 and y2 - y1 <= 256:  # a small ROI lies in one crop
                assert ((win[:, 0] <= x1) & (win[:, 1] <= y1) & (win[:, 2] >= x2) & (win[:, 3] >= y2)).any()


# ---------------------------------------------------------------------------------------------------------------
# TwoStageDetector
# ---------------------------------------------------------------------------------------------------------------


def _det640(*args, **kwargs):
    """A TwoStageDetector with 640 px crops (the expected values below are derived for that crop size) and, unless
    asked, no zoom verification (these tests count the crops' model calls; tests/models/test_verify.py has its own)."""
    kwargs.setdefault("verifier", None)
    return TwoStageDetector(*args, crop_size=640, **kwargs)


def test_no_roi_gives_nothing_without_calling_the_detector():
    model = BrightBoxModel()
    det = TwoStageDetector(FixedProposer([[], []]), model, policy=NONE, direct_max_tiles=0)
    out = det([_rect_image(500, 700, (10, 10, 40, 40)), torch.zeros(3, 300, 300)])
    assert [o["boxes"].shape for o in out] == [(0, 4), (0, 4)]
    assert model.calls == []
    assert det.last_stats["crops"] == 0 and det.last_stats["detector_pixel_ratio"] == 0.0


def test_a_base_slicer_with_max_tile_side_cuts_the_full_pass_into_covering_tiles():
    # no ROI, the full DSS pass: 45 m on a 4K frame -> 1152 x 648 (thesis Table 3.2), one tile of at most 1920 px
    img = 0.9 * _rect_image(2160, 3840, (1900, 1000, 2000, 1100))
    model = BrightBoxModel()
    base = SlicedDetector(model, tile_size=640, overlap=0.2, max_tile_side=1920)
    det = TwoStageDetector(FixedProposer([[]]), base, no_roi="sliced", verifier=None)
    assert det.sliced.max_tile_side == 1920
    det([img], altitudes=[45.0])
    assert [s for c in model.calls for s in c] == [(3, 648, 1152)]
    assert det.last_stats["sliced_tiles"] == 1


def test_no_roi_sliced_is_the_full_dss_sliced_pass():
    img = 0.9 * _rect_image(2160, 3840, (1900, 1000, 2000, 1100), (400, 200, 460, 230))
    model = BrightBoxModel()
    det = TwoStageDetector(FixedProposer([[]]), model, no_roi="sliced")
    got = det([img], altitudes=[45.0])[0]
    ref = AltitudeAwareDetector(SlicedDetector(BrightBoxModel(), tile_size=640, overlap=0.2, batch_size=8))(
        [img], altitudes=[45.0])[0]
    torch.testing.assert_close(got["boxes"], ref["boxes"])
    n_tiles = count_tiles(648, 1152, 640, 0.2)
    assert sum(len(c) for c in model.calls) == n_tiles
    assert det.last_stats["sliced_images"] == 1 and det.last_stats["sliced_tiles"] == n_tiles
    assert det.last_stats["detector_pixel_ratio"] == pytest.approx(n_tiles * 640 * 640 / (648 * 1152))


def test_a_frame_scaled_to_one_tile_skips_the_proposer():
    img = 0.9 * _rect_image(2160, 3840, (1900, 1000, 2000, 1100))
    prop = FixedProposer([[[1900, 1000, 2000, 1100]]])
    det = _det640(prop, BrightBoxModel())
    got = det([img], altitudes=[20.0])[0]  # dss_v2: 640 x 360, one tile
    ref = AltitudeAwareDetector(SlicedDetector(BrightBoxModel()))([img], altitudes=[20.0])[0]
    torch.testing.assert_close(got["boxes"], ref["boxes"])
    assert prop.calls == 0 and det.last_stats["direct_images"] == 1 and det.last_stats["sliced_tiles"] == 1
    det = _det640(prop, BrightBoxModel(), direct_max_tiles=0)
    det([img], altitudes=[20.0])
    assert prop.calls == 1 and det.last_stats["crops"] == 0 and det.last_stats["sliced_images"] == 1  # capped


@pytest.mark.parametrize("extract", ["resize", "roi_align"])
def test_boxes_map_back_exactly_through_the_dss_scale(extract):
    # 3840 x 2160 at 45 m: dss_v2 gives 1152 x 648, scale 0.3 exactly
    model = FixedBoxModel([[10.0, 20.0, 50.0, 60.0]])
    det = _det640(FixedProposer([[[1900, 1000, 2000, 1100]]]), model, extract=extract)
    out = det([torch.zeros(3, 2160, 3840)], altitudes=[45.0])[0]
    # ROI scaled: [570, 300, 600, 330], grown by 32: [538, 268, 632, 362]; crop centred and shifted inside:
    # x0 = 538 + (94 - 640) // 2 = 265, y0 = max(268 - 273, 0) = 0
    x0, y0 = 265, 0
    expected = torch.tensor([[(x0 + 10) / 0.3, (y0 + 20) / 0.3, (x0 + 50) / 0.3, (y0 + 60) / 0.3]])
    torch.testing.assert_close(out["boxes"], expected)
    assert det.last_stats["crops"] == 1


@pytest.mark.parametrize("extract", ["resize", "roi_align"])
def test_detections_land_on_the_object_in_original_pixels(extract):
    img = _rect_image(2160, 3840, (1900, 1000, 2000, 1100))
    det = TwoStageDetector(FixedProposer([[[1890, 990, 2010, 1110]]]), BrightBoxModel(), extract=extract)
    out = det([img], altitudes=[45.0])[0]
    assert out["boxes"].shape == (1, 4)
    # the crop sees the rescaled object (edges blurred by the resampling): within one scaled pixel
    torch.testing.assert_close(out["boxes"], torch.tensor([[1900.0, 1000.0, 2000.0, 1100.0]]), atol=1 / 0.3,
                               rtol=0)


@pytest.mark.parametrize("extract", ["resize", "roi_align"])
def test_uint8_frames_give_the_float_frames_detections(extract):
    img = _rect_image(2160, 3840, (1900, 1000, 2000, 1100))
    u8 = (img * 255).to(torch.uint8)
    seen = []

    def proposer(images):
        seen.extend(im.dtype for im in images)
        return [{"boxes": torch.tensor([[1890.0, 990.0, 2010.0, 1110.0]]), "scores": torch.ones(1)}]

    det = TwoStageDetector(proposer, BrightBoxModel(), extract=extract, proposer_input="original")
    out_u8 = det([u8], altitudes=[45.0])[0]
    out_f = det([img], altitudes=[45.0])[0]
    assert seen == [torch.float32, torch.float32]  # the proposer always gets floats
    torch.testing.assert_close(out_u8["boxes"], out_f["boxes"], atol=1 / 0.3, rtol=0)
    assert det.last_stats["crops"] == 1


def test_a_proposer_that_accepts_uint8_gets_the_uint8_frames_as_they_are():
    img = _rect_image(2160, 3840, (1900, 1000, 2000, 1100))
    u8 = (img * 255).to(torch.uint8)
    seen = []

    class Uint8Proposer:
        accepts_uint8 = True

        def __call__(self, images):
            seen.extend((im.dtype, im.data_ptr()) for im in images)
            return [{"boxes": torch.tensor([[1890.0, 990.0, 2010.0, 1110.0]]), "scores": torch.ones(1)}]

    det = TwoStageDetector(Uint8Proposer(), BrightBoxModel(), proposer_input="original")
    out_u8 = det([u8], altitudes=[45.0])[0]
    out_f = det([img], altitudes=[45.0])[0]
    assert seen == [(torch.uint8, u8.data_ptr()), (torch.float32, img.data_ptr())]  # no copy of either
    torch.testing.assert_close(out_u8["boxes"], out_f["boxes"], atol=1 / 0.3, rtol=0)


def test_proposer_on_the_scaled_frame():
    seen = []

    def proposer(images):
        seen.extend(tuple(im.shape) for im in images)
        return [{"boxes": torch.tensor([[570.0, 300.0, 600.0, 330.0]]), "scores": torch.ones(1)}]  # scaled px

    img = _rect_image(2160, 3840, (1900, 1000, 2000, 1100))
    det = TwoStageDetector(proposer, BrightBoxModel(), proposer_input="scaled")
    out = det([img], altitudes=[45.0])[0]
    assert seen == [(3, 648, 1152)]
    torch.testing.assert_close(out["boxes"], torch.tensor([[1900.0, 1000.0, 2000.0, 1100.0]]), atol=1 / 0.3, rtol=0)


def test_rois_touching_the_border_and_an_image_smaller_than_a_crop():
    img = _rect_image(1000, 1500, (0, 0, 30, 20))
    model = BrightBoxModel()
    det = _det640(FixedProposer([[[0, 0, 30, 20]]]), model, policy=NONE)
    torch.testing.assert_close(det([img])[0]["boxes"], torch.tensor([[0.0, 0.0, 30.0, 20.0]]))
    corner = _rect_image(1000, 1500, (1480, 990, 1500, 1000))
    det = _det640(FixedProposer([[[1470, 980, 1500, 1000]]]), model, policy=NONE)
    torch.testing.assert_close(det([corner])[0]["boxes"], torch.tensor([[1480.0, 990.0, 1500.0, 1000.0]]))
    # 300 x 400 image, the crop is padded; a box reaching into the padding is clipped to the image
    small = _rect_image(300, 400, (380, 250, 400, 300))
    det = _det640(FixedProposer([[[370, 240, 400, 300]]]), FixedBoxModel([[380.0, 250.0, 600.0, 620.0]]),
                           policy=NONE, direct_max_tiles=0, cap_crops=False)
    torch.testing.assert_close(det([small])[0]["boxes"], torch.tensor([[380.0, 250.0, 400.0, 300.0]]))
    assert det.last_stats["crops"] == 1 and det.last_stats["direct_images"] == 0
    assert model.calls[-1] == [(3, 640, 640)]


def test_overlapping_rois_are_merged_into_one_region_and_crop():
    img = _rect_image(1000, 1500, (700, 500, 730, 520))
    rois = [[690, 490, 760, 530], [720, 510, 800, 560], [800, 600, 820, 610]]  # third: close after growth
    det = TwoStageDetector(FixedProposer([rois]), BrightBoxModel(), policy=NONE)
    out = det([img])[0]
    assert det.last_stats["rois"] == 3 and det.last_stats["regions"] == 1 and det.last_stats["crops"] == 1
    torch.testing.assert_close(out["boxes"], torch.tensor([[700.0, 500.0, 730.0, 520.0]]))


def test_roi_larger_than_a_crop_is_tiled_and_a_straddling_object_merged():
    # ROI grown to [68, 68, 1332, 432]: crops at x 68, 580, 692; the object [690, 720) is cut by the first
    # crop's right edge (708) and the third crop's left edge (692)
    img = _rect_image(1000, 1500, (690, 200, 720, 230))
    model = BrightBoxModel()
    det = _det640(FixedProposer([[[100, 100, 1300, 400]]]), model, policy=NONE, merge="greedy_nmm")
    out = det([img])[0]
    assert det.last_stats["crops"] == 3
    torch.testing.assert_close(out["boxes"], torch.tensor([[690.0, 200.0, 720.0, 230.0]]))
    # without merging or fragment suppression, the boxes of the three crops come back separately
    sliced = SlicedDetector(model, merge="none", fragments=False)
    det = _det640(FixedProposer([[[100, 100, 1300, 400]]]), sliced, policy=NONE)
    frags = sorted(det([img])[0]["boxes"][:, 0].tolist())
    assert frags == [690.0, 690.0, 692.0]
    # with it (the default), the first crop's piece [690, 708) x 30, cut by that crop's right edge and covered
    # by the middle crop's whole box (30 x 30 >= 1.5 x 18 x 30), is dropped; the third crop's [692, 720) is
    # cut too but only 30 / 28 smaller than the whole box, so it stays for the merge
    det = _det640(FixedProposer([[[100, 100, 1300, 400]]]), model, policy=NONE, merge="none")
    assert sorted(det([img])[0]["boxes"][:, 0].tolist()) == [690.0, 692.0]


def test_crops_of_several_images_are_batched_together():
    rois = [[100, 100, 120, 120], [1200, 100, 1220, 120], [700, 900, 720, 920]]  # three separate crops
    model = BrightBoxModel()
    det = _det640(FixedProposer([rois, rois, rois]), model, policy=NONE, batch_size=4)
    imgs = torch.zeros(3, 3, 1000, 1500)
    det(imgs)
    assert [len(c) for c in model.calls] == [4, 4, 1]
    assert det.last_stats["crops"] == 9
    assert det.last_stats["detector_pixel_ratio"] == pytest.approx(9 * 640 * 640 / (3 * 1000 * 1500))


def test_dense_rois_fall_back_to_the_sliced_pass_unless_disabled():
    rois = [[x, y, x + 10, y + 10] for x in range(0, 1400, 200) for y in range(0, 900, 300)]
    img = _rect_image(1000, 1500, (400, 300, 410, 310))
    model = BrightBoxModel()
    det = _det640(FixedProposer([rois]), model, policy=NONE)
    out = det([img])[0]
    assert det.last_stats["sliced_images"] == 1 and det.last_stats["crops"] == 0
    assert sum(len(c) for c in model.calls) == count_tiles(1000, 1500, 640, 0.2)
    torch.testing.assert_close(out["boxes"], torch.tensor([[400.0, 300.0, 410.0, 310.0]]))
    det = _det640(FixedProposer([rois]), model, policy=NONE, cap_crops=False)
    det([img])
    assert det.last_stats["sliced_images"] == 0 and det.last_stats["crops"] >= count_tiles(1000, 1500, 640, 0.2)


def test_a_sliced_detector_lends_its_model_and_settings():
    model = BrightBoxModel()
    sliced = SlicedDetector(model, tile_size=320, overlap=0.25, batch_size=2, merge="nms", score_threshold=0.95)
    det = TwoStageDetector(FixedProposer([[[100, 100, 120, 120]]]), sliced, policy=NONE)
    assert det.model is model and det.crop_size == 320  # the default crop size (not the tile's)
    assert TwoStageDetector(FixedProposer([[[1, 1, 2, 2]]]), SlicedDetector(model, tile_size=640)).crop_size == 320
    assert det.sliced.merge == "nms" and det.sliced.batch_size == 2
    out = det([_rect_image(1000, 1500, (100, 100, 120, 120))])[0]
    assert model.calls[-1] == [(3, 320, 320)]
    assert out["boxes"].shape == (0, 4)  # score 0.9 < the sliced detector's threshold 0.95


def test_min_roi_score_and_per_image_cameras_and_metas():
    img = _rect_image(2160, 3840, (1900, 1000, 2000, 1100))
    prop = FixedProposer([[[1890, 990, 2010, 1110], [10, 10, 20, 20]]])  # scores 1.0 and 0.5
    det = _det640(prop, BrightBoxModel(), min_roi_score=0.8)
    out = det([img], cameras=["dji_mavic_4k"], metas=[{"altitude_m": 45.0}])[0]
    assert det.last_stats["rois"] == 1
    assert det.last_stats["detector_pixel_ratio"] == pytest.approx(640 * 640 / (648 * 1152))
    assert out["boxes"].shape == (1, 4)


def test_real_proposers_fit_the_interface():
    from maritime_sod.vae import ConvVAE, RoiProposer
    from maritime_sod.vae.proposers import OtsuProposer

    sea = torch.full((3, 256, 320), 0.2)
    sea[:, 100:110, 150:162] = 0.95
    det = TwoStageDetector(OtsuProposer(), BrightBoxModel(), policy=NONE, direct_max_tiles=0)
    out = det([sea])[0]
    assert det.last_stats["rois"] >= 1
    torch.testing.assert_close(out["boxes"], torch.tensor([[150.0, 100.0, 162.0, 110.0]]))
    torch.manual_seed(0)
    options = {"vae": ConvVAE("compact").eval(), "threshold": 0.0, "samples": 1}  # random weights: ROIs anywhere
    det = TwoStageDetector.from_names("vae", BrightBoxModel(), proposer_options=options, policy=NONE,
                                      direct_max_tiles=0)
    assert isinstance(det.proposer, RoiProposer)
    out = det([sea])
    assert len(out) == 1 and set(out[0]) == {"boxes", "scores", "labels"}
    assert isinstance(TwoStageDetector.from_names("otsu", BrightBoxModel()).proposer, OtsuProposer)


def test_proposer_registry():
    with pytest.raises(ValueError, match=r"proposer: expected one of .*'otsu'.*'vae'"):
        get_proposer("thermal")
    register_proposer("fixed_test", lambda **kw: FixedProposer([[]]))
    try:
        assert isinstance(get_proposer("fixed_test"), FixedProposer)
        with pytest.raises(ValueError, match="already registered"):
            register_proposer("fixed_test", lambda: None)
    finally:
        PROPOSERS.pop("fixed_test")


@pytest.mark.parametrize("kwargs, match", [
    ({"proposer": 3}, "proposer: expected a callable"),
    ({"detector": "fcos"}, "detector: expected a torch.nn.Module"),
    ({"crop_size": 0}, "crop_size: expected a positive int, got 0"),
    ({"context_px": -1}, "context_px: expected a finite number >= 0.0, got -1"),
    ({"no_roi": "full"}, r"no_roi: expected one of \['none', 'sliced'\], got 'full'"),
    ({"extract": "crop"}, "extract: expected one of"),
    ({"merge": "wbf"}, "merge: expected one of"),
    ({"batch_size": 0}, "batch_size: expected None or an int >= 1"),
    ({"match_threshold": 2.0}, "match_threshold: expected a float in"),
    ({"crop_overlap": 1.0}, r"crop_overlap: expected a float in \[0, 1\)"),
    ({"direct_max_tiles": -1}, "direct_max_tiles: expected an int >= 0, got -1"),
    ({"proposer_input": "thermal"}, r"proposer_input: expected one of \['original', 'scaled'\]"),
    ({"policy": "dss_v9"}, "name: expected one of"),
])
def test_bad_arguments(kwargs, match):
    args = {"proposer": FixedProposer([[]]), "detector": BrightBoxModel(), **kwargs}
    with pytest.raises(ValueError, match=match):
        TwoStageDetector(**args)


def test_bad_call_inputs():
    det = TwoStageDetector(FixedProposer([[]]), BrightBoxModel(), policy=NONE, direct_max_tiles=0)
    with pytest.raises(ValueError, match="altitudes: expected 1 values"):
        det([torch.zeros(3, 64, 64)], altitudes=[10.0, 20.0])
    with pytest.raises(ValueError, match="cameras: expected a list of 1 cameras"):
        det([torch.zeros(3, 64, 64)], cameras=["dji_mavic_4k", None])
    with pytest.raises(ValueError, match="images: expected"):
        det(torch.zeros(64, 64))
    bad = TwoStageDetector(FixedProposer([[], []]), BrightBoxModel(), policy=NONE, direct_max_tiles=0)  # 2 for 1
    with pytest.raises(ValueError, match="proposer: expected a list of 1 dicts"):
        bad([torch.zeros(3, 64, 64)])
    inverted = TwoStageDetector(lambda ims: [{"boxes": torch.tensor([[50.0, 0, 10, 10]]), "scores": torch.ones(1)}],
                                BrightBoxModel(), policy=NONE, direct_max_tiles=0)
    with pytest.raises(ValueError, match="proposer boxes of image 0"):
        inverted([torch.zeros(3, 64, 64)])
    with pytest.raises(ValueError, match="rois: expected a Tensor"):
        plan_crops(torch.zeros(4), 10, 10)
    with pytest.raises(ValueError, match="crop_size: expected a positive int"):
        plan_crops(torch.zeros(0, 4), 10, 10, crop_size=-3)


def test_benchmark_rows_report_crops_and_stage_times():
    from benchmarks.fps_vs_map import _two_stage_setup

    model = BrightBoxModel()
    sliced = SlicedDetector(model, tile_size=640, overlap=0.2, batch_size=8)
    setup = _two_stage_setup("two_stage_otsu", model, sliced)
    sea = torch.full((3, 700, 900), 0.2)
    sea[:, 100:110, 150:162] = 0.95
    meta = {"altitude_m": 40.0, "camera": None, "source": None}
    out = setup.run(sea, meta)
    torch.testing.assert_close(out["boxes"], torch.tensor([[150.0, 100.0, 162.0, 110.0]]))
    assert setup.tiles(700, 900, meta) == 1  # one crop instead of the 4 tiles of the frame
    stats = setup.stats()
    assert set(stats) == {"detector_pixel_ratio", "proposer_ms", "detector_ms"}
    assert stats["detector_pixel_ratio"] == pytest.approx(320 * 320 / (700 * 900))  # one 320 px crop (the default)
    assert stats["proposer_ms"] > 0 and stats["detector_ms"] > 0
