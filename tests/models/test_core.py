"""maritime_sod.models.core: the inference core the pipelines compose (values derived by hand)."""
import pytest
import torch

from maritime_sod.models import SlicedDetector
from maritime_sod.models.core import (Detections, LazyFrames, MergeSpec, detect_windows, images_for_resize,
                                      merge_per_image, prepare_images, rescale, run_model, size_scale, unscale_results)

from .stubs import FixedBoxModel


def test_run_model_flattens_outputs_with_the_input_index():
    model = FixedBoxModel([[1, 2, 3, 4], [5, 6, 7, 8]], scores=[0.9, 0.8], labels=[1, 2])
    dets = run_model(model, [torch.zeros(3, 8, 8)] * 3)
    assert dets.boxes.shape == (6, 4) and dets.image.tolist() == [0, 0, 1, 1, 2, 2]
    assert dets.labels.tolist() == [1, 2] * 3 and len(dets) == 6


def test_detect_windows_shifts_boxes_and_clips_them_to_their_window():
    # a box reaching outside its 640 px window at (100, 200): shifted by (100, 200), then clipped to the window
    model = FixedBoxModel([[-10.0, 5.0, 700.0, 30.0]])
    windows = torch.tensor([[100, 200, 740, 840], [0, 0, 640, 640]])
    dets = detect_windows(model, [torch.zeros(3, 640, 640)] * 2, windows, torch.tensor([3, 5]))
    assert dets.boxes.tolist() == [[100.0, 205.0, 740.0, 230.0], [0.0, 5.0, 640.0, 30.0]]
    assert dets.image.tolist() == [3, 5]


def test_merge_per_image_clips_drops_and_merges_each_image():
    boxes = torch.tensor([[10.0, 10.0, 50.0, 50.0],    # image 0, kept
                          [12.0, 12.0, 48.0, 48.0],    # image 0, suppressed by the first (IoU 0.81 > 0.5)
                          [90.0, 90.0, 130.0, 95.0],   # image 0, clipped to x2 = 100
                          [120.0, 0.0, 150.0, 10.0],   # image 0, entirely outside the 100 px frame: dropped
                          [0.0, 0.0, 5.0, 5.0],        # image 1, below the score threshold
                          [1.0, 1.0, 9.0, 9.0]])       # image 1, kept
    dets = Detections(boxes, torch.tensor([0.9, 0.8, 0.7, 0.95, 0.05, 0.6]), torch.ones(6, dtype=torch.int64),
                      torch.tensor([0, 0, 0, 0, 1, 1]))
    out = merge_per_image(dets, [(100, 100), (20, 20), (30, 30)], MergeSpec("nms", "iou", 0.5), score_threshold=0.1)
    assert len(out) == 3
    assert out[0]["boxes"].tolist() == [[10.0, 10.0, 50.0, 50.0], [90.0, 90.0, 100.0, 95.0]]
    assert out[0]["scores"].tolist() == pytest.approx([0.9, 0.7])
    assert out[1]["boxes"].tolist() == [[1.0, 1.0, 9.0, 9.0]]
    assert out[2]["boxes"].shape == (0, 4) and out[2]["labels"].dtype == torch.int64


def test_merge_per_image_without_detections():
    out = merge_per_image(Detections.empty(), [(10, 10)] * 2, MergeSpec())
    assert [o["boxes"].shape for o in out] == [(0, 4), (0, 4)]


@pytest.mark.parametrize("kwargs, match", [
    (dict(merge="wbf"), r"merge: expected one of \['greedy_nmm', 'nmm', 'nms', 'none'\], got 'wbf'"),
    (dict(match_metric="giou"), r"match_metric: expected one of \['ios', 'iou'\], got 'giou'"),
    (dict(match_threshold=1.5), r"match_threshold: expected a float in \[0, 1\], got 1.5"),
])
def test_merge_spec_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MergeSpec(**kwargs)


def test_rescale_and_unscale_results_round_trip():
    image = torch.zeros(3, 200, 300, dtype=torch.uint8)
    (scaled, same), (scale, none) = rescale([image, image], [(100, 150), (200, 300)])
    assert scaled.dtype == torch.float32 and scaled.shape == (3, 100, 150) and none is None
    assert same.dtype == torch.float32 and same.shape == (3, 200, 300)
    assert scale.tolist() == [0.5, 0.5] and size_scale((200, 300), (100, 150)).tolist() == [0.5, 0.5]
    res = {"boxes": torch.tensor([[10.0, 20.0, 160.0, 40.0]]), "scores": torch.tensor([0.5]),
           "labels": torch.tensor([1])}
    back = unscale_results([res, res], [scale, None], [(200, 300), (200, 300)])
    assert back[0]["boxes"].tolist() == [[20.0, 40.0, 300.0, 80.0]]  # 320 clipped to the 300 px width
    assert back[1]["boxes"].tolist() == [[10.0, 20.0, 160.0, 40.0]]


def test_images_for_resize_keeps_a_channels_last_frame_without_a_copy():
    hwc = torch.randint(0, 256, (40, 60, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    view = hwc.permute(2, 0, 1)  # the channels-last view load_image and the video readers return
    (kept,) = images_for_resize([view])
    assert kept.data_ptr() == view.data_ptr() and kept.stride() == (1, 180, 3)
    (from_numpy,) = images_for_resize([hwc.numpy()])
    assert from_numpy.data_ptr() == hwc.data_ptr() and from_numpy.stride() == (1, 180, 3)
    # the same frames out of the resize as from channels-first memory
    (a, same_a), _ = rescale([kept, kept], [(20, 30), (40, 60)])
    (b, same_b), _ = rescale([view.contiguous(), view.contiguous()], [(20, 30), (40, 60)])
    assert torch.equal(a, b) and torch.equal(same_a, same_b) and same_a.is_contiguous()


def test_lazy_frames_convert_each_frame_once():
    frames = LazyFrames([torch.full((3, 40, 60), 255, dtype=torch.uint8)], [(20, 30)])
    assert frames.full(0).dtype == torch.float32 and frames.full(0) is frames.full(0)
    assert frames.scaled(0).shape == (3, 20, 30) and float(frames.scaled(0).max()) == pytest.approx(1.0)


def test_validation_can_be_skipped_for_trusted_float_frames():
    frame = torch.full((3, 16, 16), 2.0)  # out of range
    with pytest.raises(ValueError, match=r"image: expected float values in \[0, 1\], got range \[2, 2\]"):
        prepare_images([frame])
    (same,) = prepare_images([frame], validate=False)
    assert float(same.max()) == 2.0  # passed on unchecked and unclamped
    det = SlicedDetector(FixedBoxModel([[1, 1, 4, 4]]), tile_size=16, validate=False)
    assert det([frame])[0]["boxes"].tolist() == [[1.0, 1.0, 4.0, 4.0]]
    with pytest.raises(ValueError, match="image: expected float values in"):
        SlicedDetector(FixedBoxModel([[1, 1, 4, 4]]), tile_size=16)([frame])


def test_sliced_detector_detect_and_detections_api(float_dtype):
    # one 8 px box per 16 px tile of a 16 x 32 frame (2 tiles, no overlap): two boxes, shifted by 0 and 16
    det = SlicedDetector(FixedBoxModel([[2, 2, 10, 10]]), tile_size=16, overlap=0, merge="none")
    frame = torch.zeros(3, 16, 32, dtype=float_dtype)
    raw = det.detections([frame.float()])
    assert raw.boxes.tolist() == [[2.0, 2.0, 10.0, 10.0], [18.0, 2.0, 26.0, 10.0]]
    assert det.detect([frame.float()])[0]["boxes"].tolist() == raw.boxes.tolist()
    assert det([frame])[0]["boxes"].tolist() == raw.boxes.tolist()
    det.merge = "greedy_nmm"  # the merge settings stay checked when changed
    assert det.merge_spec.merge == "greedy_nmm"
    with pytest.raises(ValueError, match="merge: expected one of"):
        det.merge = "wbf"


def test_flatten_outputs_and_to_frames():
    from maritime_sod.models.core import flatten_outputs, to_frames

    outs = [{"boxes": torch.tensor([[1.0, 2.0, 3.0, 4.0]]), "scores": torch.tensor([0.5]),
             "labels": torch.tensor([2])},
            {"boxes": torch.zeros(0, 4), "scores": torch.zeros(0), "labels": torch.zeros(0, dtype=torch.int64)},
            {"boxes": torch.tensor([[0.0, 0.0, 10.0, 10.0], [5.0, 5.0, 6.0, 6.0]]), "scores": torch.tensor([0.9, 0.1]),
             "labels": torch.tensor([1, 1])}]
    dets = flatten_outputs(outs, "cpu")
    assert dets.image.tolist() == [0, 2, 2] and dets.scores.tolist() == pytest.approx([0.5, 0.9, 0.1])
    # window 2 at (100, 50), 8 px wide: its first box shifted to (100, 50, 110, 60), then clipped to x2 = 108
    windows = torch.tensor([[0, 0, 8, 8], [0, 0, 8, 8], [100, 50, 108, 58]])
    frames = to_frames(dets, windows, torch.tensor([7, 7, 9]))
    assert frames.boxes.tolist() == [[1.0, 2.0, 3.0, 4.0], [100.0, 50.0, 108.0, 58.0], [105.0, 55.0, 106.0, 56.0]]
    assert frames.image.tolist() == [7, 9, 9] and frames.window.tolist()[1] == [100.0, 50.0, 108.0, 58.0]


@pytest.mark.parametrize("merge", ["greedy_nmm", "nmm", "nms"])
def test_merge_per_image_with_fragments_equals_the_two_passes_in_turn(merge):
    # the core shares one candidate search between the fragment filter and the merge: same boxes as filtering
    # with `suppress_fragments` and merging with `merge_predictions` one after the other
    from maritime_sod.tiling.fragments import FragmentFilter, suppress_fragments
    from maritime_sod.tiling.merge import merge_predictions

    g = torch.Generator().manual_seed(0)
    windows = torch.tensor([[0, 0, 700, 700], [580, 0, 1280, 700]])[torch.randint(0, 2, (600,), generator=g)]
    wh = torch.rand(600, 2, generator=g) * 150 + 2
    xy = windows[:, :2] + torch.rand(600, 2, generator=g) * (700 - wh)  # inside its 700 px window
    boxes = torch.cat([xy, xy + wh], 1)
    scores, labels = torch.rand(600, generator=g), torch.randint(1, 4, (600,), generator=g)
    dets = Detections(boxes, scores, labels, torch.zeros(600, dtype=torch.int64), windows.float())
    (out,) = merge_per_image(dets, [(700, 1280)], MergeSpec(merge, "ios", 0.5), fragments=FragmentFilter())
    keep = suppress_fragments(boxes, scores, windows.float(), 700, 1280)
    ref = merge_predictions(boxes[keep], scores[keep], labels[keep], merge, "ios", 0.5)
    assert 0 < int((~keep).sum()) and all(torch.equal(out[k], r) for k, r in zip(("boxes", "scores", "labels"), ref))


def test_scaled_input_caps_grows_detections_per_img_and_restores_it_even_on_error():
    from maritime_sod.models.core import scaled_input_caps

    class Capped:
        detections_per_img, topk_candidates = 100, 1000

    m = Capped()
    with scaled_input_caps(m, 2.5):
        assert (m.detections_per_img, m.topk_candidates) == (250, 1000)  # ceil(2.5 * 100); topk stays
    assert m.detections_per_img == 100
    with pytest.raises(RuntimeError):
        with scaled_input_caps(m, 3.01):
            assert m.detections_per_img == 301
            raise RuntimeError("boom")
    assert m.detections_per_img == 100
    with scaled_input_caps(m, 0.5):  # a smaller tile keeps the model's cap
        assert m.detections_per_img == 100
    plain = object()  # a model without the attribute is left alone
    with scaled_input_caps(plain, 4.0):
        pass


def test_windows_per_call_by_hand():
    from maritime_sod.models.core import ACCELERATOR_BATCH_SIZE, CPU_BATCH_PIXELS, windows_per_call

    assert CPU_BATCH_PIXELS == 819_200  # two 640 x 640 tiles
    cpu = torch.device("cpu")
    assert windows_per_call(None, (640, 640), cpu) == 2  # 819200 // 409600
    assert windows_per_call(None, (648, 800), cpu) == 1  # a fitted tile: 518400 px, two would be 1036800
    assert windows_per_call(None, (128, 128), "cpu") == 50  # 819200 // 16384
    assert windows_per_call(None, (3000, 3000), cpu) == 1  # larger than the budget: still one per call
    assert windows_per_call(5, (640, 640), cpu) == 5  # the caller's number wins
    assert windows_per_call(None, (640, 640), "cuda") == ACCELERATOR_BATCH_SIZE == 8
    assert windows_per_call(None, (640, 640), torch.device("meta")) == 8


@pytest.mark.parametrize("batch_size, window, match", [
    (0, (640, 640), "batch_size: expected None or a positive int, got 0"),
    (2.5, (640, 640), "batch_size: expected None or a positive int, got 2.5"),
    (True, (640, 640), "batch_size: expected None or a positive int, got True"),
    (None, (0, 640), "window: expected an int >= 1, got 0"),
])
def test_windows_per_call_errors(batch_size, window, match):
    from maritime_sod.models.core import windows_per_call

    with pytest.raises(ValueError, match=match):
        windows_per_call(batch_size, window, "cpu")


def test_sliced_detector_default_batches_by_pixels_on_cpu_and_matches_batch_eight():
    from .stubs import BrightBoxModel

    img = torch.zeros(3, 1200, 1900)
    img[0, 100:140, 300:350] = 1.0
    img[0, 900:960, 1500:1530] = 1.0
    auto_model, eight_model = BrightBoxModel(), BrightBoxModel()
    auto = SlicedDetector(auto_model, tile_size=640, overlap=0.2)([img])[0]
    eight = SlicedDetector(eight_model, tile_size=640, overlap=0.2, batch_size=8)([img])[0]
    # 1900 x 1200 with 640 px tiles at 128 px overlap: 4 columns x 3 rows = 12 tiles
    assert sum(len(c) for c in auto_model.calls) == sum(len(c) for c in eight_model.calls) == 12
    assert [len(c) for c in auto_model.calls] == [2] * 6
    assert [len(c) for c in eight_model.calls] == [8, 4]
    for key in ("boxes", "scores", "labels"):
        assert torch.equal(auto[key], eight[key])
    assert auto["boxes"].tolist() == [[300.0, 100.0, 350.0, 140.0], [1500.0, 900.0, 1530.0, 960.0]]


def test_sliced_detector_tiles_above_half_the_budget_go_one_per_call_on_cpu():
    from .stubs import BrightBoxModel

    model = BrightBoxModel()
    # 1152 x 648 with max_stretch 0.25: two 648 x 640 tiles side by side (README "Fitted tiles"): 414720 px each,
    # two would be 829440 > 819200, so one per call
    SlicedDetector(model, tile_size=640, overlap=0.2, max_stretch=0.25)([torch.zeros(3, 648, 1152)])
    assert model.calls == [[(3, 648, 640)], [(3, 648, 640)]]
    model.calls.clear()
    # 800 x 800: one tile stretched to 800 along both axes (640 * 1.25), 640000 px: one per call
    SlicedDetector(model, tile_size=640, overlap=0.2, max_stretch=0.25)([torch.zeros(3, 800, 800)] * 2)
    assert model.calls == [[(3, 800, 800)], [(3, 800, 800)]]


def test_windows_per_call_follows_a_models_fixed_batch():
    from types import SimpleNamespace

    from maritime_sod.models.core import windows_per_call

    static = SimpleNamespace(fixed_batch=4)  # as an exported runner of a static batch of 4
    assert windows_per_call(None, (640, 640), "cpu", static) == 4  # not 2: fewer would be padded to 4
    assert windows_per_call(None, (128, 128), "cuda", static) == 4
    assert windows_per_call(3, (640, 640), "cpu", static) == 3  # the caller's number still wins
    assert windows_per_call(None, (640, 640), "cpu", SimpleNamespace(fixed_batch=None)) == 2  # dynamic batch


def test_sliced_detector_batches_tiles_by_the_models_fixed_batch():
    from .stubs import BrightBoxModel

    model = BrightBoxModel()
    model.fixed_batch = 5
    SlicedDetector(model, tile_size=640, overlap=0.2)([torch.zeros(3, 1200, 1900)])  # 12 tiles
    assert [len(c) for c in model.calls] == [5, 5, 2]
