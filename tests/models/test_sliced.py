"""maritime_sod.models.sliced: SlicedDetector and AltitudeAwareDetector with stand-in models."""
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from maritime_sod.models import AltitudeAwareDetector, SlicedDetector
from maritime_sod.tiling.fragments import FragmentFilter
from maritime_sod.tiling.grid import tile_grid

from .stubs import BrightBoxModel, FixedBoxModel


def _image_with_rect(h, w, x1, y1, x2, y2):
    img = torch.zeros(3, h, w)
    img[:, y1:y2, x1:x2] = 1.0
    return img


def test_maps_tile_boxes_back_exactly_and_merges_duplicates():
    # the rectangle spans several overlapping 128 px tiles: fragments merge back into the exact box
    img = _image_with_rect(300, 400, 90, 100, 150, 130)
    model = BrightBoxModel()
    out = SlicedDetector(model, tile_size=128, overlap=0.25, batch_size=4)([img])
    assert len(out) == 1
    torch.testing.assert_close(out[0]["boxes"], torch.tensor([[90.0, 100.0, 150.0, 130.0]]))
    assert out[0]["labels"].tolist() == [1]
    torch.testing.assert_close(out[0]["scores"], torch.tensor([0.9]))


def test_batches_tiles_and_counts_forward_calls():
    model = BrightBoxModel()
    img = torch.zeros(3, 300, 400)
    SlicedDetector(model, tile_size=128, overlap=0.25, batch_size=4)([img, torch.zeros(3, 128, 128)])
    n = tile_grid(300, 400, 128, 0.25).shape[0] + 1
    sizes = [len(c) for c in model.calls]
    assert sum(sizes) == n
    assert sizes == [4] * (n // 4) + ([n % 4] if n % 4 else [])
    assert all(s == (3, 128, 128) for c in model.calls for s in c)


def test_each_image_gets_its_own_boxes():
    imgs = [_image_with_rect(200, 260, 10, 20, 30, 40), _image_with_rect(150, 130, 100, 50, 120, 60)]
    out = SlicedDetector(BrightBoxModel(), tile_size=128, overlap=0.2, batch_size=3)(imgs)
    torch.testing.assert_close(out[0]["boxes"], torch.tensor([[10.0, 20.0, 30.0, 40.0]]))
    torch.testing.assert_close(out[1]["boxes"], torch.tensor([[100.0, 50.0, 120.0, 60.0]]))


def test_boxes_outside_the_tile_are_clipped_to_the_tile_window():
    model = FixedBoxModel([[-50.0, -50.0, 500.0, 500.0]])
    img = torch.zeros(3, 200, 300)
    out = SlicedDetector(model, tile_size=128, overlap=0.25, merge="none")([img])[0]
    windows = tile_grid(200, 300, 128, 0.25).float()
    got = sorted(map(tuple, out["boxes"].tolist()))
    assert got == sorted(map(tuple, windows.tolist()))


def test_image_smaller_than_a_tile():
    img = _image_with_rect(50, 60, 40, 30, 70, 60)[:, :50, :60]  # rectangle cut by the border
    model = FixedBoxModel([[5.0, 5.0, 20.0, 20.0], [40.0, 40.0, 100.0, 100.0]], labels=[1, 2])
    out = SlicedDetector(model, tile_size=128)([img])[0]
    torch.testing.assert_close(out["boxes"], torch.tensor([[5.0, 5.0, 20.0, 20.0], [40.0, 40.0, 60.0, 50.0]]))
    bright = SlicedDetector(BrightBoxModel(), tile_size=128)([img])[0]
    torch.testing.assert_close(bright["boxes"], torch.tensor([[40.0, 30.0, 60.0, 50.0]]))


def test_boxes_empty_after_clipping_are_dropped_and_no_detections_work():
    model = FixedBoxModel([[200.0, 200.0, 300.0, 300.0]])  # entirely outside a 128 tile
    out = SlicedDetector(model, tile_size=128)([torch.zeros(3, 128, 128)])[0]
    assert out["boxes"].shape == (0, 4) and out["scores"].shape == (0,) and out["labels"].shape == (0,)
    out = SlicedDetector(BrightBoxModel(), tile_size=64)(torch.zeros(2, 3, 100, 100))
    assert [o["boxes"].shape[0] for o in out] == [0, 0]


def tiles_only_count(model, img):
    return SlicedDetector(model, tile_size=128, overlap=0.25, merge="none", fragments=False)([img])[0]["boxes"].shape[0]


def test_full_image_pass_is_merged_with_tiles():
    img = _image_with_rect(200, 300, 20, 30, 250, 180)  # larger than a 128 tile
    model = BrightBoxModel(score_by_area=True)
    tiles_only = SlicedDetector(model, tile_size=128, overlap=0.25)([img])[0]
    assert [20.0, 30.0, 250.0, 180.0] not in tiles_only["boxes"].tolist()  # only fragments
    model.calls.clear()
    out = SlicedDetector(model, tile_size=128, overlap=0.25, full_image_pass=True, merge="none",
                         fragments=False)([img])[0]
    # the whole image at model size: longest side 300 -> 128, 200 * 128 / 300 = 85.3 -> 85 rows
    assert [(3, 85, 128)] in model.calls
    # its box comes back mapped by 300 / 128 and 200 / 85; one resized pixel is 2.35 px of the original, so the
    # whole object is found within 3 px (the tiles alone only give fragments)
    err = (out["boxes"] - torch.tensor([20.0, 30.0, 250.0, 180.0])).abs().amax(dim=1)
    assert int((err <= 3.0).sum()) == 1 and out["boxes"].shape[0] == tiles_only_count(model, img) + 1


def test_full_image_pass_skips_images_that_fit_one_tile():
    model = BrightBoxModel()
    SlicedDetector(model, tile_size=128, full_image_pass=True)([_image_with_rect(100, 120, 10, 10, 20, 20)])
    assert model.calls == [[(3, 100, 120)]]  # the single tile only, no second pass


def test_score_threshold_and_batched_tensor_input():
    model = FixedBoxModel([[1.0, 1.0, 5.0, 5.0], [10.0, 10.0, 20.0, 20.0]], scores=[0.2, 0.8])
    out = SlicedDetector(model, tile_size=64, score_threshold=0.5)(torch.zeros(2, 3, 64, 64))
    assert [o["boxes"].tolist() for o in out] == [[[10.0, 10.0, 20.0, 20.0]]] * 2


def test_input_conversion_uint8_grayscale_rgba():
    rect = np.zeros((100, 120), np.uint8)
    rect[10:20, 30:50] = 255
    model = BrightBoxModel()
    det = SlicedDetector(model, tile_size=64)
    expected = torch.tensor([[30.0, 10.0, 50.0, 20.0]])
    torch.testing.assert_close(det([rect])[0]["boxes"], expected)                         # grayscale HW uint8
    rgba = np.dstack([rect, rect, rect, np.full_like(rect, 7)])
    torch.testing.assert_close(det([rgba])[0]["boxes"], expected)                         # RGBA HWC
    u16 = torch.from_numpy(rect.astype(np.int32) * 257).to(torch.uint16)[None]
    torch.testing.assert_close(det([u16])[0]["boxes"], expected)                          # uint16 1xHxW


@pytest.mark.parametrize("bad, match", [
    (torch.full((3, 20, 20), 1.5), r"image: expected float values in \[0, 1\], got range \[1.5, 1.5\]"),
    (torch.full((3, 20, 20), float("nan")), "NaN"),
    (torch.zeros(1, 2, 3, 20, 20), "images: expected a Tensor"),
    (torch.zeros(5, 20, 20), "image: expected a tensor"),
    ([], "images: expected at least one image"),
])
def test_bad_inputs(bad, match):
    det = SlicedDetector(BrightBoxModel(), tile_size=64)
    with pytest.raises(ValueError, match=match):
        det(bad if isinstance(bad, list) or bad.dim() == 5 else [bad])


def test_bad_settings():
    with pytest.raises(ValueError, match="merge: expected one of"):
        SlicedDetector(BrightBoxModel(), merge="wbf")
    with pytest.raises(ValueError, match=r"overlap: expected a float in \[0, 1\), got 1.2"):
        SlicedDetector(BrightBoxModel(), overlap=1.2)
    with pytest.raises(ValueError, match="batch_size: expected None or an int >= 1, got 0"):
        SlicedDetector(BrightBoxModel(), batch_size=0)
    with pytest.raises(ValueError, match="model: expected a torch.nn.Module"):
        SlicedDetector(lambda x: x)


def test_wrapped_model_stays_in_eval_mode():
    model = BrightBoxModel()
    det = SlicedDetector(model)
    det.train()
    assert not model.training


@dataclass(frozen=True)
class _AltitudePolicy:
    """Half size above 50 m, native below (records the altitudes it saw)."""
    seen: list

    def target_size(self, height, width, altitude_m=None, camera=None):
        self.seen.append(altitude_m)
        if altitude_m is not None and altitude_m > 50:
            return height // 2, width // 2
        return height, width


def test_altitude_aware_maps_boxes_back_exactly():
    img = _image_with_rect(200, 300, 40, 60, 100, 120)  # even coordinates: exact after a 1/2 resize
    seen = []
    det = AltitudeAwareDetector(SlicedDetector(BrightBoxModel(), tile_size=128, overlap=0.25),
                                policy=_AltitudePolicy(seen))
    out = det([img, img], altitudes=[80.0, 10.0])
    assert seen == [80.0, 10.0]
    for o in out:
        torch.testing.assert_close(o["boxes"], torch.tensor([[40.0, 60.0, 100.0, 120.0]]))
    # altitude from dataset meta dicts
    seen.clear()
    det([img], metas=[{"altitude_m": 70.0, "source": None}])
    assert seen == [70.0]


def test_altitude_aware_resizes_uint8_before_converting_to_float():
    img = (_image_with_rect(200, 300, 40, 60, 100, 120) * 255).round().to(torch.uint8)
    seen_tiles = []

    class Spy(BrightBoxModel):
        def forward(self, images):
            seen_tiles.extend(images)
            return super().forward(images)

    det = AltitudeAwareDetector(SlicedDetector(Spy(), tile_size=64, overlap=0.25), policy=_AltitudePolicy([]))
    out_u8 = det([img], altitudes=[80.0])[0]
    assert seen_tiles and all(t.dtype == torch.float32 for t in seen_tiles)
    # resized as uint8: every value the model sees is a multiple of 1/255 (a float resize would give others)
    values = torch.cat([t.reshape(-1) for t in seen_tiles]) * 255
    assert torch.allclose(values, values.round(), atol=1e-3)
    out_f = det([img.float() / 255], altitudes=[80.0])[0]
    torch.testing.assert_close(out_u8["boxes"], out_f["boxes"])
    torch.testing.assert_close(out_u8["boxes"], torch.tensor([[40.0, 60.0, 100.0, 120.0]]))
    hwc = img.permute(1, 2, 0).numpy().copy()  # a decoded numpy image takes the same path
    torch.testing.assert_close(det([hwc], altitudes=[80.0])[0]["boxes"], out_u8["boxes"])


def test_altitude_aware_with_named_policies():
    img = _image_with_rect(200, 300, 40, 60, 100, 120)
    det = AltitudeAwareDetector(SlicedDetector(BrightBoxModel(), tile_size=256), policy="longest_side")
    assert det.policy.target_size(200, 300) == (427, 640)
    out = det([img])[0]
    torch.testing.assert_close(out["boxes"], torch.tensor([[40.0, 60.0, 100.0, 120.0]]), atol=0.75, rtol=0)
    none = AltitudeAwareDetector(SlicedDetector(BrightBoxModel(), tile_size=128), policy="none")
    torch.testing.assert_close(none([img], altitudes=[30.0])[0]["boxes"], torch.tensor([[40.0, 60.0, 100.0, 120.0]]))
    default = AltitudeAwareDetector(SlicedDetector(BrightBoxModel(), tile_size=64))
    assert type(default.policy).__name__ != "_AltitudePolicy"  # dss_v2 by default


def test_altitude_aware_bad_arguments():
    det = AltitudeAwareDetector(SlicedDetector(BrightBoxModel(), tile_size=64), policy="none")
    with pytest.raises(ValueError, match="altitudes: expected 2 values"):
        det([torch.zeros(3, 10, 10)] * 2, altitudes=[10.0])
    with pytest.raises(ValueError, match=r"altitudes\[0\]: expected a positive altitude"):
        det([torch.zeros(3, 10, 10)], altitudes=[-3.0])
    with pytest.raises(ValueError, match="camera: expected None, a preset name or a Camera"):
        AltitudeAwareDetector(det.sliced, camera=3)


def test_altitude_aware_applies_the_size_prior_when_altitude_is_known():
    # Mavic 4K at 50 m: GSD = 2 * 50 * tan(32.5 deg) / 3840 = 0.01659 m/px. A 1300 px "swimmer" (21.6 m; its
    # tile fragments 540, 640 and 376 px: 9.0, 10.6, 6.2 m) is longer than the default swimmer range 0.13-4.2 m:
    # dropped; a 60 px one (1.0 m) is kept.
    gsd = 2 * 50 * np.tan(np.radians(32.5)) / 3840
    assert 376 * gsd == pytest.approx(6.24, abs=0.01)
    big = _image_with_rect(2160, 3840, 100, 100, 1400, 300)
    small = _image_with_rect(2160, 3840, 100, 100, 160, 120)
    sliced = SlicedDetector(BrightBoxModel(), tile_size=640, overlap=0.2, merge="nms", match_metric="iou")
    det = AltitudeAwareDetector(sliced, policy="none", camera="dji_mavic_4k")
    out_big, out_small = det([big, small], altitudes=[50.0, 50.0])
    assert out_big["boxes"].shape[0] == 0
    assert out_small["boxes"].tolist() == [[100.0, 100.0, 160.0, 120.0]]
    # no altitude: nothing to judge sizes by, kept; size_prior=None: off
    assert det([big])[0]["boxes"].shape[0] >= 1
    off = AltitudeAwareDetector(sliced, policy="none", camera="dji_mavic_4k", size_prior=None)
    assert off([big], altitudes=[50.0])[0]["boxes"].shape[0] >= 1
    with pytest.raises(ValueError, match="size_prior: expected 'default', None or a SizePrior"):
        AltitudeAwareDetector(sliced, size_prior="yes")


def test_validate_modes_reach_every_pipeline_built_on_the_sliced_detector():
    from maritime_sod.models import FieldDetector, TwoStageDetector
    from maritime_sod.tiling.scaling import dss_policy

    none = dss_policy("none")

    def no_rois(images):
        return [{"boxes": torch.zeros(0, 4), "scores": torch.zeros(0)} for _ in images]

    def pipelines(validate):
        sliced = SlicedDetector(BrightBoxModel(), tile_size=128, validate=validate)
        aware = AltitudeAwareDetector(sliced, policy=none, size_prior=None)
        return {"sliced": sliced, "altitude-aware": aware,
                "two-stage": TwoStageDetector(no_rois, sliced, policy=none, size_prior=None),
                "field": FieldDetector(aware, score_threshold=None)}

    one_pixel = torch.full((3, 200, 300), 0.2)
    one_pixel[2, 5, 100] = 2.0  # row 5: not read by the default row sample (rows 0, 4, 8, ..., 199)
    in_0_255 = torch.full((3, 200, 300), 100.0)  # a float frame in 0-255 by mistake
    for name, det in pipelines(True).items():
        assert len(det([one_pixel])) == 1, name
        with pytest.raises(ValueError, match=r"image: expected float values in \[0, 1\], got range \[100, 100\]"):
            det([in_0_255])
    for name, det in pipelines("full").items():
        with pytest.raises(ValueError, match=r"image: expected float values in \[0, 1\], got range \[0.2, 2\]"):
            det([one_pixel])
    for name, det in pipelines(False).items():
        assert len(det([in_0_255])) == 1, name  # no check at all
    assert SlicedDetector(BrightBoxModel(), validate=np.bool_(False)).validate is False
    with pytest.raises(ValueError, match=r"validate: expected True, False or 'full', got 'yes'"):
        SlicedDetector(BrightBoxModel(), validate="yes")


def test_sliced_detector_drops_fragments_by_default():
    # a 230 x 150 object in a 300 x 200 image, 128 px tiles at 25 % overlap (stride 96): every tile sees a piece
    img = _image_with_rect(200, 300, 20, 30, 250, 180)
    model = BrightBoxModel(score_by_area=True)
    off = SlicedDetector(model, tile_size=128, overlap=0.25, full_image_pass=True, merge="none", fragments=False)
    on = SlicedDetector(model, tile_size=128, overlap=0.25, full_image_pass=True, merge="none")
    n_off, kept = off([img])[0]["boxes"], on([img])[0]["boxes"]
    assert on.fragments == FragmentFilter() and off.fragments is None
    assert kept.shape[0] < n_off.shape[0]
    # the full-frame pass's whole box survives: within 3 px of the object (one resized pixel is 2.35 px)
    err = (kept - torch.tensor([20.0, 30.0, 250.0, 180.0])).abs().amax(dim=1)
    assert int((err <= 3.0).sum()) == 1


def test_max_stretch_cuts_fitted_tiles_and_maps_boxes_back_per_image():
    # 162 x 288 with 128 px tiles at 25 % (overlap 32, step 96): fixed rows 1 + ceil(34 / 96) = 2, cols
    # 1 + ceil(160 / 96) = 3. At 30 % stretch (longest 166): rows 1 tile of 162; cols 2 tiles of
    # ceil((288 + 32) / 2) = 160. The second image (128 x 200) keeps 128 rows; cols 1 + ceil(72 / 96) = 2 fixed,
    # 1 tile would be 200 > 166: 2 tiles of 128.
    a = _image_with_rect(162, 288, 140, 120, 170, 150)  # across the two columns' overlap
    b = _image_with_rect(128, 200, 10, 10, 30, 20)
    model = BrightBoxModel()
    out = SlicedDetector(model, tile_size=128, overlap=0.25, batch_size=8, max_stretch=0.3)([a, b])
    shapes = sorted(s for c in model.calls for s in c)
    assert shapes == sorted([(3, 162, 160)] * 2 + [(3, 128, 128)] * 2)
    torch.testing.assert_close(out[0]["boxes"], torch.tensor([[140.0, 120.0, 170.0, 150.0]]))
    torch.testing.assert_close(out[1]["boxes"], torch.tensor([[10.0, 10.0, 30.0, 20.0]]))
    fixed = BrightBoxModel()
    SlicedDetector(fixed, tile_size=128, overlap=0.25, batch_size=8)([a, b])
    assert sum(len(c) for c in fixed.calls) == 2 * 3 + 2


def test_max_tile_side_runs_a_frame_that_fits_as_one_input_and_covers_larger_ones():
    # 162 x 288 with 128 px tiles at 25 % (overlap 32): fixed 2 x 3 tiles; max_tile_side 300 fits the frame: one
    # input of 162 x 288. 128 x 400: columns 400 > 300: k = ceil((400 - 32) / (300 - 32)) = 2 tiles of
    # ceil((400 + 32) / 2) = 216; rows 128 = the tile.
    a = _image_with_rect(162, 288, 140, 120, 170, 150)
    b = _image_with_rect(128, 400, 190, 10, 230, 20)  # across the two columns' overlap (184-216)
    model = BrightBoxModel()
    det = SlicedDetector(model, tile_size=128, overlap=0.25, batch_size=8, max_tile_side=300)
    out = det([a, b])
    shapes = sorted(s for c in model.calls for s in c)
    assert shapes == sorted([(3, 162, 288)] + [(3, 128, 216)] * 2)
    torch.testing.assert_close(out[0]["boxes"], torch.tensor([[140.0, 120.0, 170.0, 150.0]]))
    torch.testing.assert_close(out[1]["boxes"], torch.tensor([[190.0, 10.0, 230.0, 20.0]]))
    assert det.tile_size_for(162, 288) == (162, 288) and det.count_tiles(162, 288) == 1
    assert det.count_tiles(128, 400) == 2 and "max_tile_side=300" in repr(det)


class _CappedModel(BrightBoxModel):
    """BrightBoxModel with torchvision's per-input caps; records them at each call."""

    def __init__(self):
        super().__init__()
        self.detections_per_img, self.topk_candidates, self.seen = 100, 1000, []

    def forward(self, images):
        self.seen.append((self.detections_per_img, self.topk_candidates))
        return super().forward(images)


def test_max_tile_side_grows_the_models_box_cap_with_the_tile_area_and_restores_it():
    # one 162 x 288 input instead of 128 x 128 tiles: area ratio 46656 / 16384 = 2.848 -> 285 boxes kept; the
    # candidates before the model's NMS stay capped at 1000
    model = _CappedModel()
    SlicedDetector(model, tile_size=128, overlap=0.25, max_tile_side=300)([_image_with_rect(162, 288, 5, 5, 9, 9)])
    assert model.seen == [(285, 1000)]
    assert (model.detections_per_img, model.topk_candidates) == (100, 1000)
    model.seen.clear()
    SlicedDetector(model, tile_size=128, overlap=0.25)([_image_with_rect(162, 288, 5, 5, 9, 9)])
    assert set(model.seen) == {(100, 1000)}  # the fixed tiles keep the model's caps


def test_max_tile_side_bad_values_name_the_argument():
    with pytest.raises(ValueError, match=r"max_tile_side: expected an int >= the tile side 640, got 500"):
        SlicedDetector(BrightBoxModel(), max_tile_side=500)
    with pytest.raises(ValueError, match=r"max_tile_side: expected an int >= the tile side 640, got 1920.0"):
        SlicedDetector(BrightBoxModel(), max_tile_side=1920.0)
    with pytest.raises(ValueError, match=r"max_tile_side: expected max_stretch=0 with it .*got max_stretch=0.25"):
        SlicedDetector(BrightBoxModel(), max_stretch=0.25, max_tile_side=1920)


def test_max_stretch_bad_value_names_the_argument():
    with pytest.raises(ValueError, match="max_stretch"):
        SlicedDetector(BrightBoxModel(), max_stretch=-1)
