"""The zoom verification (maritime_sod.models.verify): windows, fusion, the module, and its place in the pipelines.

Every expected value is worked out by hand in the test from the documented rules."""
import pytest
import torch

from maritime_sod.models import AltitudeAwareDetector, SlicedDetector, TwoStageDetector
from maritime_sod.models.core import Detections
from maritime_sod.models.verify import ZoomVerifier, first_look_scales, fuse_zoom, resolve_verifier, zoom_windows
from maritime_sod.tiling.scaling import dss_policy

from .stubs import BrightBoxModel

NONE = dss_policy("none")


def _image(h, w, rect, dtype=torch.float32):
    """Tensor[3, h, w]: zeros with channel 0 at 1 inside rect = (x1, y1, x2, y2)."""
    img = torch.zeros(3, h, w, dtype=dtype)
    x1, y1, x2, y2 = rect
    img[0, y1:y2, x1:x2] = 255 if dtype == torch.uint8 else 1.0
    return img


def _res(boxes, scores, labels):
    return {"boxes": torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4),
            "scores": torch.tensor(scores, dtype=torch.float32), "labels": torch.tensor(labels, dtype=torch.int64)}


# ------------------------------------------------------------------------------------------------- zoom_windows
def test_zoom_windows_centred_moved_inside_and_grown_for_large_boxes(device):
    boxes = torch.tensor([[100, 100, 110, 110],    # centre 105: 128 px from 105 - 64 = 41
                          [0, 0, 10, 10],          # centre 5: start -59, moved to 0
                          [990, 995, 1000, 1000],  # centre (995, 997.5): start (931, 934), moved to 1000 - 128
                          [100, 100, 300, 200]],   # long side 200: 1.5 x 200 = 300 px, centre (200, 150)
                         dtype=torch.float32, device=device)
    win = zoom_windows(boxes, 1000, 1000, window=128, context=1.5)
    assert win.dtype == torch.int64 and win.device.type == device.type
    assert win.cpu().tolist() == [[41, 41, 169, 169], [0, 0, 128, 128], [872, 872, 1000, 1000], [50, 0, 350, 300]]


def test_zoom_windows_of_a_frame_smaller_than_the_window_are_the_frame():
    win = zoom_windows(torch.tensor([[10.0, 10.0, 20.0, 20.0]]), height=80, width=100, window=128)
    assert win.tolist() == [[0, 0, 100, 80]]


def test_zoom_windows_empty_and_errors():
    assert zoom_windows(torch.zeros(0, 4), 100, 100).shape == (0, 4)
    with pytest.raises(ValueError, match="window"):
        zoom_windows(torch.zeros(0, 4), 100, 100, window=0)
    with pytest.raises(ValueError, match="context"):
        zoom_windows(torch.zeros(0, 4), 100, 100, context=0.5)
    with pytest.raises(ValueError, match=r"boxes: expected a Tensor\[K, 4\], got torch.Size\(\[3\]\)"):
        zoom_windows(torch.zeros(3), 100, 100)
    with pytest.raises(ValueError, match="height"):
        zoom_windows(torch.zeros(0, 4), 0, 100)


# ----------------------------------------------------------------------------------------------------- fuse_zoom
def _fusion_case(device):
    boxes = torch.tensor([[0, 0, 10, 10], [50, 50, 60, 60], [200, 200, 210, 210]], dtype=torch.float32,
                         device=device)
    scores = torch.tensor([0.6, 0.4, 0.02], device=device)
    labels = torch.tensor([1, 2, 1], device=device)
    candidates = torch.tensor([0, 1], device=device)
    zoom = Detections(
        torch.tensor([[1, 0, 11, 10],     # window 0, class 1: IoU 90 / 110 = 0.818 with box 0, score 0.8
                      [0, 0, 10, 10],     # window 0, class 2: another class, ignored
                      [50, 50, 60, 60],   # window 1, class 2: confirms box 1 with 0.2 (below its 0.4)
                      [0, 0, 10, 10]],    # window 1, class 1: box 0's place but not box 0's window
                     dtype=torch.float32, device=device),
        torch.tensor([0.8, 0.99, 0.2, 0.95], device=device), torch.tensor([1, 2, 2, 1], device=device),
        torch.tensor([0, 0, 1, 1], device=device))
    return boxes, scores, labels, candidates, zoom


def test_fuse_zoom_means_the_two_looks_and_takes_the_better_scored_box(device):
    boxes, scores, labels, candidates, zoom = _fusion_case(device)
    b, s = fuse_zoom(boxes, scores, labels, candidates, zoom, weight=0.5, match_iou=0.3)
    # box 0: 0.5 * 0.6 + 0.5 * 0.8 = 0.7, takes the zoom box; box 1: 0.5 * 0.4 + 0.5 * 0.2 = 0.3, keeps its box;
    # box 2 (not looked at): 0.5 * 0.02
    torch.testing.assert_close(s.cpu(), torch.tensor([0.7, 0.3, 0.01]))
    torch.testing.assert_close(b.cpu(), torch.tensor([[1.0, 0, 11, 10], [50, 50, 60, 60], [200, 200, 210, 210]]))
    assert boxes[0].tolist() == [0.0, 0.0, 10.0, 10.0]  # inputs untouched


def test_fuse_zoom_weight_and_match_iou():
    boxes, scores, labels, candidates, zoom = _fusion_case("cpu")
    _, s = fuse_zoom(boxes, scores, labels, candidates, zoom, weight=0.25)
    torch.testing.assert_close(s, torch.tensor([0.75 * 0.6 + 0.25 * 0.8, 0.75 * 0.4 + 0.25 * 0.2, 0.75 * 0.02]))
    # at IoU 0.9 the shifted box (0.818) no longer confirms box 0: zoom score 0, its own box kept
    b, s = fuse_zoom(boxes, scores, labels, candidates, zoom, match_iou=0.9)
    torch.testing.assert_close(s, torch.tensor([0.3, 0.3, 0.01]))
    assert b[0].tolist() == [0.0, 0.0, 10.0, 10.0]
    with pytest.raises(ValueError, match="weight"):
        fuse_zoom(boxes, scores, labels, candidates, zoom, weight=1.5)
    with pytest.raises(ValueError, match="match_iou"):
        fuse_zoom(boxes, scores, labels, candidates, zoom, match_iou=-0.1)


def test_fuse_zoom_empty_inputs():
    empty = Detections.empty()
    b, s = fuse_zoom(torch.zeros(0, 4), torch.zeros(0), torch.zeros(0, dtype=torch.int64),
                     torch.zeros(0, dtype=torch.int64), empty)
    assert b.shape == (0, 4) and s.shape == (0,)
    # candidates but no zoom boxes: every score halved, boxes kept
    b, s = fuse_zoom(torch.tensor([[0.0, 0, 5, 5]]), torch.tensor([0.8]), torch.tensor([1]), torch.tensor([0]), empty)
    torch.testing.assert_close(s, torch.tensor([0.4]))
    assert b.tolist() == [[0.0, 0.0, 5.0, 5.0]]


def test_fuse_zoom_prefer_zoom_takes_a_lower_scored_confirming_box():
    boxes = torch.tensor([[50.0, 50, 60, 60], [100, 100, 110, 110]])
    scores, labels, candidates = torch.tensor([0.4, 0.7]), torch.tensor([2, 1]), torch.tensor([0, 1])
    # window 0: a class-2 box shifted by 1 px (IoU 90 / 110 = 0.818) at 0.2, below the candidate's 0.4;
    # window 1: nothing of class 1
    zoom = Detections(torch.tensor([[51.0, 50, 61, 60]]), torch.tensor([0.2]), torch.tensor([2]), torch.tensor([0]))
    b, s = fuse_zoom(boxes, scores, labels, candidates, zoom)  # default: only a higher score takes the box
    assert b.tolist() == boxes.tolist()
    b, s = fuse_zoom(boxes, scores, labels, candidates, zoom, prefer_zoom=torch.tensor([True, True]))
    # box 0 takes the zoom box whatever its score; box 1 has no confirming box and keeps its own
    assert b.tolist() == [[51.0, 50.0, 61.0, 60.0], [100.0, 100.0, 110.0, 110.0]]
    torch.testing.assert_close(s, torch.tensor([0.5 * 0.4 + 0.5 * 0.2, 0.5 * 0.7]))  # scores as without it
    b, _ = fuse_zoom(boxes, scores, labels, candidates, zoom, prefer_zoom=torch.tensor([False, True]))
    assert b.tolist() == boxes.tolist()
    with pytest.raises(ValueError, match=r"prefer_zoom: expected a BoolTensor\[2\] \(one flag per candidate\), "
                                         r"got torch.bool of shape \(3,\)"):
        fuse_zoom(boxes, scores, labels, candidates, zoom, prefer_zoom=torch.ones(3, dtype=torch.bool))
    with pytest.raises(ValueError, match="prefer_zoom: .* got torch.float32"):
        fuse_zoom(boxes, scores, labels, candidates, zoom, prefer_zoom=torch.ones(2))


# -------------------------------------------------------------------------------------------------- ZoomVerifier
def test_candidates_are_the_best_scores_above_min_score():
    scores = torch.tensor([0.3, 0.9, 0.01, 0.3, 0.5])
    assert ZoomVerifier(max_candidates=3).candidates(scores).tolist() == [1, 4, 0]
    assert ZoomVerifier(max_candidates=5).candidates(scores).tolist() == [1, 4, 0, 3]  # 0.01 < min_score 0.05
    assert ZoomVerifier().candidates(torch.zeros(0)).tolist() == []


def test_verifier_looks_again_at_native_resolution_and_re_scores():
    img = _image(400, 600, (300, 200, 312, 210))
    model = BrightBoxModel()  # one box around the bright pixels, score 0.9, class 1
    res = _res([[298, 199, 314, 211]], [0.4], [1])
    out = ZoomVerifier(window=64)(model, [img], [res])[0]
    # window: 64 px centred on (306, 205) -> x 274..338, y 173..237; the bright box in it is (26, 27, 38, 37),
    # i.e. (300, 200, 312, 210) in the frame: IoU 120 / 192 = 0.625 with the candidate, score 0.9 > 0.4
    assert model.calls == [[(3, 64, 64)]]
    torch.testing.assert_close(out["boxes"], torch.tensor([[300.0, 200.0, 312.0, 210.0]]))
    torch.testing.assert_close(out["scores"], torch.tensor([0.5 * 0.4 + 0.5 * 0.9]))
    assert out["labels"].tolist() == [1]
    # the same from a uint8 frame
    out8 = ZoomVerifier(window=64)(BrightBoxModel(), [_image(400, 600, (300, 200, 312, 210), torch.uint8)], [res])[0]
    torch.testing.assert_close(out8["boxes"], out["boxes"])
    torch.testing.assert_close(out8["scores"], out["scores"])


def test_verifier_maps_boxes_of_a_resized_window_back():
    img = _image(600, 800, (300, 200, 400, 300))
    res = _res([[300, 200, 400, 300]], [0.5], [1])
    model = BrightBoxModel()
    out = ZoomVerifier(window=64, context=1.5)(model, [img], [res])[0]
    # a 100 px box: a 150 px window (x 275..425, y 175..325) resized to 64 px; the bright box maps back by
    # 150 / 64 = 2.34 px per crop pixel, within one crop pixel of the truth
    assert model.calls == [[(3, 64, 64)]]
    torch.testing.assert_close(out["boxes"], torch.tensor([[300.0, 200.0, 400.0, 300.0]]), atol=2.4, rtol=0)
    torch.testing.assert_close(out["scores"], torch.tensor([0.5 * 0.5 + 0.5 * 0.9]))


def test_crops_give_each_axis_its_own_factor_back():
    # a 200 px box in a 170 px tall frame: a 300 px window cut to 300 x 170 (x 150..450), resized by 128 / 300 to
    # 128 x round(170 * 128 / 300) = 128 x 73, so back to the frame by 300 / 128 in x and 170 / 73 in y
    img = torch.zeros(3, 170, 600, dtype=torch.uint8)
    v = ZoomVerifier()
    windows = zoom_windows(torch.tensor([[200.0, 20.0, 400.0, 150.0]]), 170, 600, v.window, v.context)
    assert windows.tolist() == [[150, 0, 450, 170]]
    (crop,), factors = v.crops(img, windows)
    assert crop.shape == (3, 73, 128) and crop.dtype == torch.float32
    torch.testing.assert_close(factors, torch.tensor([[300 / 128, 170 / 73]]))
    # a window no larger than `window` is not resized: factors 1
    (small,), ones = v.crops(img, torch.tensor([[0, 0, 100, 80]]))
    assert small.shape == (3, 80, 100) and ones.tolist() == [[1.0, 1.0]]
    assert v.crops(img, torch.zeros(0, 4, dtype=torch.int64))[1].shape == (0, 2)


def test_magnify_enlarges_small_boxes_windows_at_the_same_input_size():
    img = _image(400, 600, (300, 200, 312, 210))
    res = _res([[298, 199, 314, 211]], [0.4], [1])
    model = BrightBoxModel()
    v = ZoomVerifier(window=64, magnify=2.0)
    assert v.min_side == 32
    out = v(model, [img], [res])[0]
    # a 16 px box: a 32 px window (max(64 / 2, 1.5 * 16 = 24)) centred on (306, 205): x 290..322, y 189..221,
    # resized by 2 to 64 px. The bright pixels (10..22, 11..21 in the window) upsampled bilinearly cross 0.5 at
    # 2 * 10 = 20 and 2 * 22 = 44 (x), 22 and 42 (y), and map back by 0.5 to the frame's (300, 200, 312, 210)
    assert model.calls == [[(3, 64, 64)]]
    torch.testing.assert_close(out["boxes"], torch.tensor([[300.0, 200.0, 312.0, 210.0]]))
    torch.testing.assert_close(out["scores"], torch.tensor([0.5 * 0.4 + 0.5 * 0.9]))


def test_magnify_crops_and_factors():
    img = torch.zeros(3, 300, 400, dtype=torch.uint8)
    v = ZoomVerifier(magnify=2.0)  # window 128: min side 64, up to 2x
    # a 60 px window -> 120 px (2x, not 128 / 60); a 100 px window -> 128 px; a 256 px window -> 128 px (down)
    windows = torch.tensor([[0, 0, 60, 60], [0, 0, 100, 100], [0, 0, 256, 256]])
    crops, factors = v.crops(img, windows)
    assert [tuple(c.shape[-2:]) for c in crops] == [(120, 120), (128, 128), (128, 128)]
    torch.testing.assert_close(factors, torch.tensor([[0.5, 0.5], [100 / 128, 100 / 128], [2.0, 2.0]]))
    # a frame smaller than the window: 30 x 20 px, enlarged by 2 (the cap) to 60 x 40
    (tiny,), f = v.crops(torch.zeros(3, 20, 30), zoom_windows(torch.tensor([[5.0, 5.0, 10.0, 10.0]]), 20, 30,
                                                             v.min_side, v.context))
    assert tiny.shape == (3, 40, 60) and f.tolist() == [[0.5, 0.5]]
    # magnify 1 (the default) never enlarges: the window of a small box is `window` px, as it is
    assert ZoomVerifier().min_side == 128
    with pytest.raises(ValueError, match="magnify"):
        ZoomVerifier(magnify=0.5)


def test_take_box_native_takes_the_box_of_a_window_seen_at_native_resolution():
    img = _image(400, 600, (300, 200, 312, 210))
    res = _res([[298, 199, 314, 211]], [0.95], [1])  # scored above the model's 0.9
    # a 64 px window, not resized: "native" takes the zoom box, "higher" (the default) keeps the candidate's;
    # the score is the mean of the two looks either way
    assert ZoomVerifier().take_box == "higher"
    out = ZoomVerifier(window=64, take_box="native")(BrightBoxModel(), [img], [res])[0]
    torch.testing.assert_close(out["boxes"], torch.tensor([[300.0, 200.0, 312.0, 210.0]]))
    torch.testing.assert_close(out["scores"], torch.tensor([0.5 * 0.95 + 0.5 * 0.9]))
    out = ZoomVerifier(window=64)(BrightBoxModel(), [img], [res])[0]
    torch.testing.assert_close(out["boxes"], torch.tensor([[298.0, 199.0, 314.0, 211.0]]))
    torch.testing.assert_close(out["scores"], torch.tensor([0.5 * 0.95 + 0.5 * 0.9]))
    # a 108 px box: a 162 px window resized down to 64 px, so "native" keeps the better-scored candidate box too
    big = _image(600, 800, (300, 200, 400, 300))
    res = _res([[296, 196, 404, 304]], [0.95], [1])
    out = ZoomVerifier(window=64, take_box="native")(BrightBoxModel(), [big], [res])[0]
    torch.testing.assert_close(out["boxes"], torch.tensor([[296.0, 196.0, 404.0, 304.0]]))
    with pytest.raises(ValueError, match=r"take_box: expected one of \['higher', 'native', 'finer'\], got 'always'"):
        ZoomVerifier(take_box="always")


def test_take_box_finer_takes_the_native_box_only_where_the_first_look_was_downscaled():
    img = _image(400, 600, (300, 200, 312, 210))
    res = _res([[298, 199, 314, 211]], [0.95], [1])
    zoom_box, own_box = [[300.0, 200.0, 312.0, 210.0]], [[298.0, 199.0, 314.0, 211.0]]
    v = ZoomVerifier(window=64, take_box="finer")
    # the first look saw the frame at half size: the native window's box is taken (as "native")
    out = v(BrightBoxModel(), [img], [res], first_scales=[0.5])[0]
    torch.testing.assert_close(out["boxes"], torch.tensor(zoom_box))
    # the first look was already native: only a higher score would take it (as "higher"); the score is fused
    out = v(BrightBoxModel(), [img], [res], first_scales=[1.0])[0]
    torch.testing.assert_close(out["boxes"], torch.tensor(own_box))
    torch.testing.assert_close(out["scores"], torch.tensor([0.5 * 0.95 + 0.5 * 0.9]))
    # no scales given: as "native"
    torch.testing.assert_close(v(BrightBoxModel(), [img], [res])[0]["boxes"], torch.tensor(zoom_box))
    # "native" ignores the scales
    out = ZoomVerifier(window=64, take_box="native")(BrightBoxModel(), [img], [res], first_scales=[1.0])[0]
    torch.testing.assert_close(out["boxes"], torch.tensor(zoom_box))
    with pytest.raises(ValueError, match=r"first_scales: expected one scale per image \(1\), got 2"):
        v(BrightBoxModel(), [img], [res], first_scales=[0.5, 0.5])


def test_first_look_scales():
    # a 2160 x 3840 frame cut to 1080 x 1920 (exactly half), one kept native, one squeezed unevenly
    assert first_look_scales([(2160, 3840), (720, 1280), (1000, 1000)],
                             [(1080, 1920), (720, 1280), (500, 800)]) == [0.5, 1.0, 0.5]
    assert first_look_scales([], []) == []


def test_verifier_batches_several_frames_and_keeps_other_keys():
    imgs = [_image(200, 200, (50, 50, 60, 60)), _image(200, 200, (0, 0, 1, 1)), _image(300, 300, (100, 100, 110, 110))]
    results = [_res([[50, 50, 60, 60]], [0.6], [1]), _res([], [], []), _res([[100, 100, 110, 110], [0, 0, 5, 5]],
                                                                          [0.2, 0.01], [1, 1])]
    results[0]["extra"] = torch.tensor([7.0])
    model = BrightBoxModel()
    out = ZoomVerifier(window=64, batch_size=1)(model, imgs, results)
    assert [len(c) for c in model.calls] == [1, 1]  # two candidates (0.01 < min_score), one per call
    torch.testing.assert_close(out[0]["scores"], torch.tensor([0.75]))
    assert out[0]["extra"].tolist() == [7.0]
    assert out[1]["boxes"].shape == (0, 4)
    torch.testing.assert_close(out[2]["scores"], torch.tensor([0.55, 0.005]))


def test_verifier_weight_zero_is_a_no_op_and_checks():
    model = BrightBoxModel()
    res = _res([[0, 0, 4, 4]], [0.3], [1])
    out = ZoomVerifier(weight=0.0)(model, [_image(50, 50, (0, 0, 4, 4))], [res])
    assert model.calls == [] and out[0]["scores"].tolist() == pytest.approx([0.3])
    with pytest.raises(ValueError, match=r"results: expected one dict per image \(2\), got 1"):
        ZoomVerifier()(model, [torch.zeros(3, 8, 8)] * 2, [res])
    for kwargs, name in (({"window": 16}, "window"), ({"max_candidates": 0}, "max_candidates"),
                         ({"min_score": 2.0}, "min_score"), ({"weight": -1.0}, "weight"),
                         ({"match_iou": 1.5}, "match_iou"), ({"context": 0.9}, "context"),
                         ({"batch_size": 0}, "batch_size")):
        with pytest.raises(ValueError, match=name):
            ZoomVerifier(**kwargs)


def test_resolve_verifier():
    assert resolve_verifier("default") == ZoomVerifier()
    assert resolve_verifier(None) is None and resolve_verifier(False) is None
    v = ZoomVerifier(window=96)
    assert resolve_verifier(v) is v
    with pytest.raises(ValueError, match="verifier: expected 'default', None or a ZoomVerifier, got 'yes'"):
        resolve_verifier("yes")


# ---------------------------------------------------------------------------------------------- in the pipelines
def test_altitude_aware_detector_verifies_by_default_and_not_with_none():
    img = _image(500, 700, (300, 200, 310, 208))
    model = BrightBoxModel()
    on = AltitudeAwareDetector(SlicedDetector(model, tile_size=640), policy=NONE)
    assert on.verifier == ZoomVerifier()
    out = on([img])[0]
    assert (3, 128, 128) in model.calls[-1]  # the second look
    # both looks see the box exactly with 0.9: the fused score is 0.9, the box unchanged
    torch.testing.assert_close(out["scores"], torch.tensor([0.9]))
    torch.testing.assert_close(out["boxes"], torch.tensor([[300.0, 200.0, 310.0, 208.0]]))
    model.calls.clear()
    off = AltitudeAwareDetector(SlicedDetector(model, tile_size=640), policy=NONE, verifier=None)
    off([img])
    assert all(shape != (3, 128, 128) for call in model.calls for shape in call)


def test_pipelines_give_the_verifier_the_first_looks_scale(monkeypatch):
    from .test_two_stage import FixedProposer

    seen = []
    original = ZoomVerifier.__call__

    def spy(self, model, images, results, first_scales=None):
        seen.append(first_scales)
        return original(self, model, images, results, first_scales=first_scales)

    monkeypatch.setattr(ZoomVerifier, "__call__", spy)
    img = _image(500, 700, (300, 200, 310, 208))
    half = dss_policy("longest_side", size=350)  # 700 x 500 -> 350 x 250: half size
    AltitudeAwareDetector(SlicedDetector(BrightBoxModel(), tile_size=640), policy=half)([img, img])
    AltitudeAwareDetector(SlicedDetector(BrightBoxModel(), tile_size=640), policy=NONE)([img])
    TwoStageDetector(FixedProposer([[[295, 195, 315, 213]]]), SlicedDetector(BrightBoxModel(), tile_size=640),
                     policy=NONE)([img])
    assert seen == [[0.5, 0.5], [1.0], [1.0]]


def test_two_stage_detector_takes_the_verifier_argument():
    from .test_two_stage import FixedProposer

    img = _image(1000, 1500, (300, 200, 310, 208))
    model = BrightBoxModel()
    det = TwoStageDetector(FixedProposer([[[295, 195, 315, 213]]]), SlicedDetector(model, tile_size=640),
                           policy=NONE, verifier=None)
    det([img])
    assert all(shape != (3, 128, 128) for call in model.calls for shape in call)
    det = TwoStageDetector(FixedProposer([[[295, 195, 315, 213]]]), SlicedDetector(model, tile_size=640),
                           policy=NONE)
    out = det([img])[0]
    assert model.calls[-1] == [(3, 128, 128)]
    torch.testing.assert_close(out["scores"], torch.tensor([0.9]))


def test_a_fixed_size_model_is_warned_about():
    class PaddedTiles(BrightBoxModel):
        tile_size = 640  # as the exported tile runners: every input padded to 640 px

    res = _res([[300, 200, 312, 210]], [0.4], [1])
    with pytest.warns(UserWarning, match="pads every input to its tile_size 640 px.*verifier=None"):
        ZoomVerifier()(PaddedTiles(), [_image(400, 600, (300, 200, 312, 210))], [res])
