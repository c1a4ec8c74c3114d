"""The candidate re-scoring (maritime_sod.models.rescore and rescore_train): crops, fusion, labels, the module, the
checkpoint, training, and its place in the pipelines. Expected values are worked out by hand from the documented
rules."""
import math

import pytest
import torch

from maritime_sod.models import AltitudeAwareDetector, SlicedDetector
from maritime_sod.models.rescore import (CandidateClassifier, CandidateRescorer, RescorerConfig, box_log_side,
                                         candidate_crops, candidate_windows, decode_box_deltas, dihedral_box_deltas,
                                         dihedral_views,
                                         encode_box_deltas, fuse_class_probability, load_rescorer,
                                         mirror_x_deltas, mirror_y_deltas, resolve_rescorer, save_rescorer,
                                         transpose_deltas)
from maritime_sod.models.rescore_train import (augment_crops, jitter_boxes, label_candidates, match_candidates,
                                               merge_mined, mine_candidates, part_box_labels, part_boxes,
                                               train_classifier)
from maritime_sod.tiling.scaling import dss_policy

from .stubs import BrightBoxModel


def _res(boxes, scores, labels):
    return {"boxes": torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4),
            "scores": torch.tensor(scores, dtype=torch.float32), "labels": torch.tensor(labels, dtype=torch.int64)}


class _Fixed(CandidateClassifier):
    """Gives every crop the same probabilities, or p(class 1) = the crop's mean brightness when `bright`."""

    def __init__(self, probs, bright=False):
        super().__init__()
        self.probs = torch.tensor(probs, dtype=torch.float32)
        self.bright = bright

    def forward(self, crops, log_side):
        if self.bright:
            b = crops.mean(dim=(1, 2, 3)).clamp(1e-4, 1 - 1e-4)
            p = torch.zeros(len(crops), 6)
            p[:, 0], p[:, 1] = 1 - b, b
            return p.clamp(min=1e-6).log()
        return self.probs.clamp(min=1e-6).log().expand(len(crops), -1)


# ------------------------------------------------------------------------------------------------- box_log_side
def test_box_log_side_by_hand(device):
    boxes = torch.tensor([[0, 0, 8, 4], [10, 10, 10.5, 10.25], [0, 0, 3, 32]], device=device)
    out = box_log_side(boxes)
    assert out.device.type == device.type
    assert out.cpu().tolist() == pytest.approx([3.0, 0.0, 5.0])  # 8 px -> 3; under 1 px -> 1 px -> 0; 32 -> 5
    assert box_log_side(torch.zeros(0, 4)).shape == (0,)


# ------------------------------------------------------------------------------------------------- candidate_crops
def test_candidate_crops_window_and_values(device):
    img = torch.zeros(3, 100, 100, device=device)
    img[:, 40:60, 40:60] = 1.0  # a white 20 px square
    # box = the square: window 2 x 20 = 40 px centred on it (20..60 on each axis) -> the square fills the middle half
    crops = candidate_crops(img, torch.tensor([[40.0, 40, 60, 60]], device=device), crop_size=8, context=2.0,
                            min_window=12)
    assert crops.shape == (1, 3, 8, 8) and crops.dtype == torch.float32 and crops.device.type == device.type
    c = crops[0, 0].cpu()
    # the square covers crop pixels 2..5; antialiasing (a triangle filter 5 input px wide each side) blurs its edge
    assert torch.allclose(c[3:5, 3:5], torch.ones(2, 2))
    assert float(c[0, 0]) == 0.0 and float(c[7, 7]) == 0.0  # the corners are sea
    assert c.sum().item() == pytest.approx(16.0, abs=1.0)  # a quarter of the window's area is white


def test_candidate_crops_uint8_within_one_level_of_float_and_small_boxes_get_min_window(device):
    g = torch.Generator().manual_seed(0)
    img8 = torch.randint(0, 256, (3, 50, 60), generator=g, dtype=torch.uint8).to(device)
    boxes = torch.tensor([[10.0, 10, 13, 12], [0, 0, 60, 50]], device=device)
    a = candidate_crops(img8, boxes, crop_size=12)
    b = candidate_crops(img8.float() / 255.0, boxes, crop_size=12)
    assert a.shape == b.shape == (2, 3, 12, 12) and a.dtype == torch.float32 and a.device.type == device.type
    # the 60 x 50 frame's window shrunk to 12 px: on a CPU by the uint8 kernel, whole levels within one of the
    # rounded float result, so 1.5 levels of the float result (on other devices through float, equal to it)
    assert float((a - b).abs().max()) <= 1.5 / 255.0 + 1e-6
    if device.type == "cpu":
        assert torch.allclose(a * 255.0, (a * 255.0).round(), atol=1e-4)
    else:
        assert torch.allclose(a, b, atol=1e-6)
    # the 3 px box gets a 12 px window (min_window) resized 1:1 -> exactly the frame's pixels around it
    # (centre (11.5, 11): start round(11.5 - 6) = 6 (x, banker's rounding of 5.5), round(11 - 6) = 5 (y))
    assert torch.allclose(a[0], img8[:, 5:17, 6:18].float() / 255.0, atol=1e-6)


def test_candidate_crops_empty_and_errors():
    img = torch.zeros(3, 20, 20)
    assert candidate_crops(img, torch.zeros(0, 4), crop_size=16).shape == (0, 3, 16, 16)
    with pytest.raises(ValueError, match=r"image: expected a Tensor\[3, H, W\]"):
        candidate_crops(torch.zeros(20, 20), torch.zeros(0, 4))
    with pytest.raises(ValueError, match=r"boxes: expected a Tensor\[N, 4\], got shape \(3,\)"):
        candidate_crops(img, torch.zeros(3))
    boxes = torch.tensor([[2.0, 2.0, 6.0, 6.0]])
    with pytest.raises(ValueError, match=r"windows: expected a Tensor\[1, 4\] \(one per box\), got \(2, 4\)"):
        candidate_crops(img, boxes, windows=torch.zeros(2, 4, dtype=torch.long))


def test_candidate_crops_take_the_windows_given():
    torch.manual_seed(0)
    img = torch.rand(3, 40, 40)
    boxes = torch.tensor([[2.0, 2.0, 6.0, 6.0], [10.0, 12.0, 30.0, 20.0]])
    own = candidate_windows(boxes, 40, 40)
    assert torch.equal(candidate_crops(img, boxes, windows=own), candidate_crops(img, boxes))
    # another window is what is cut: the whole frame for both boxes
    whole = torch.tensor([[0, 0, 40, 40], [0, 0, 40, 40]])
    got = candidate_crops(img, boxes, crop_size=40, windows=whole)
    assert torch.allclose(got[0], img, atol=1e-6) and torch.allclose(got[1], img, atol=1e-6)


# ------------------------------------------------------------------------------------------------- fusion
def test_fuse_class_probability_by_hand(device):
    scores = torch.tensor([0.8, 0.4, 0.6], device=device)
    labels = torch.tensor([1, 2, 1], device=device)
    probs = torch.tensor([[0.1, 0.9, 0, 0, 0, 0], [0.5, 0.1, 0.4, 0, 0, 0], [0.7, 0.2, 0.1, 0, 0, 0]], device=device)
    out = fuse_class_probability(scores, labels, probs, weight=0.5)
    # (0.8 + 0.9) / 2, (0.4 + 0.4) / 2, (0.6 + 0.2) / 2
    assert out.cpu().tolist() == pytest.approx([0.85, 0.4, 0.4])
    assert fuse_class_probability(scores, labels, probs, weight=0.0).cpu().tolist() == pytest.approx([0.8, 0.4, 0.6])
    assert fuse_class_probability(scores[:0], labels[:0], probs[:0]).shape == (0,)


def test_fuse_class_probability_errors():
    s, lab, p = torch.tensor([0.5]), torch.tensor([1]), torch.ones(1, 6) / 6
    with pytest.raises(ValueError, match="weight"):
        fuse_class_probability(s, lab, p, weight=1.5)
    with pytest.raises(ValueError, match=r"probs: expected a Tensor\[N, C\]"):
        fuse_class_probability(s, lab, torch.ones(2, 6))
    with pytest.raises(ValueError, match=r"labels: expected class ids in \[0, 6\), got 7..7"):
        fuse_class_probability(s, torch.tensor([7]), p)


# ------------------------------------------------------------------------------------------------- the module
def test_rescorer_rescores_the_best_and_halves_the_rest():
    rescorer = CandidateRescorer(_Fixed([0.2, 0.6, 0.2, 0, 0, 0]), weight=0.5, max_candidates=2)
    img = torch.zeros(3, 64, 64)
    res = _res([[0, 0, 8, 8], [10, 10, 20, 20], [30, 30, 40, 40]], [0.3, 0.9, 0.5], [1, 1, 2])
    (out,) = rescorer([img], [res])
    # the two best (0.9 swimmer, 0.5 boat) looked at: (0.9 + 0.6) / 2, (0.5 + 0.2) / 2; the third: 0.3 / 2
    assert out["scores"].tolist() == pytest.approx([0.15, 0.75, 0.35], abs=1e-5)
    assert torch.equal(out["boxes"], res["boxes"]) and torch.equal(out["labels"], res["labels"])
    (empty,) = rescorer([img], [_res([], [], [])])
    assert empty["scores"].shape == (0,)


def test_rescorer_min_score_looks_only_at_boxes_above_it():
    rescorer = CandidateRescorer(_Fixed([0.2, 0.6, 0.2, 0, 0, 0]), weight=0.5, min_score=0.4)
    img = torch.zeros(3, 64, 64)
    res = _res([[0, 0, 8, 8], [10, 10, 20, 20], [30, 30, 40, 40]], [0.3, 0.9, 0.4], [1, 1, 2])
    (out,) = rescorer([img], [res])
    # 0.9 and 0.4 (>= 0.4) looked at: (0.9 + 0.6) / 2, (0.4 + 0.2) / 2; 0.3 is below: 0.3 / 2
    assert out["scores"].tolist() == pytest.approx([0.15, 0.75, 0.3], abs=1e-5)
    assert rescorer.candidates(res["scores"]).tolist() == [1, 2]
    (none,) = CandidateRescorer(_Fixed([0.2, 0.6, 0.2, 0, 0, 0]), weight=0.5, min_score=0.95)([img], [res])
    assert none["scores"].tolist() == pytest.approx([0.15, 0.45, 0.2], abs=1e-5)


def test_rescorer_min_score_keeps_the_boxes_above_a_threshold_exactly():
    # weight 0.25, threshold 0.442: any min_score <= (0.442 - 0.25) / 0.75 = 0.256 keeps the same boxes >= 0.442,
    # whatever the classifier says (here: p(class) = the crop's brightness, random frames and scores)
    torch.manual_seed(3)
    img = torch.rand(3, 96, 96)
    xy = torch.randint(0, 80, (40, 2)).float()
    res = {"boxes": torch.cat([xy, xy + torch.randint(2, 16, (40, 2))], dim=1), "scores": torch.rand(40),
           "labels": torch.ones(40, dtype=torch.int64)}
    full = CandidateRescorer(_Fixed([0] * 6, bright=True), weight=0.25, min_score=0.0)([img], [res])[0]["scores"]
    floor = CandidateRescorer(_Fixed([0] * 6, bright=True), weight=0.25, min_score=0.256)([img], [res])[0]["scores"]
    assert torch.equal(full >= 0.442, floor >= 0.442)
    assert torch.equal(full[res["scores"] >= 0.256], floor[res["scores"] >= 0.256])


def test_rescorer_object_probability_ignores_the_class():
    # p(background) 0.2: any object 0.8, whatever the label; the class's own probabilities would differ
    rescorer = CandidateRescorer(_Fixed([0.2, 0.1, 0.7, 0, 0, 0]), weight=0.5, probability="object")
    (out,) = rescorer([torch.zeros(3, 32, 32)], [_res([[0, 0, 8, 8], [10, 10, 20, 20]], [0.4, 0.6], [1, 2])])
    assert out["scores"].tolist() == pytest.approx([0.6, 0.7], abs=1e-5)  # (0.4 + 0.8) / 2, (0.6 + 0.8) / 2
    with pytest.raises(ValueError, match="probability"):
        CandidateRescorer(CandidateClassifier(), probability="any")


def test_rescorer_sees_the_frame_at_its_resolution():
    img = torch.zeros(3, 64, 64)
    img[:, 10:20, 10:20] = 1.0  # bright where the first box is, dark under the second
    rescorer = CandidateRescorer(_Fixed([0] * 6, bright=True), weight=1.0)
    (out,) = rescorer([img], [_res([[10, 10, 20, 20], [40, 40, 50, 50]], [0.5, 0.5], [1, 1])])
    # window 20 px around the bright 10 px square: a quarter bright; the dark box's window: none
    assert out["scores"].tolist() == pytest.approx([0.25, 1e-4], abs=0.02)


def test_rescorer_errors():
    with pytest.raises(ValueError, match="classifier: expected a CandidateClassifier"):
        CandidateRescorer(torch.nn.Linear(2, 2))
    with pytest.raises(ValueError, match="weight"):
        CandidateRescorer(CandidateClassifier(), weight=-0.1)
    with pytest.raises(ValueError, match="max_candidates"):
        CandidateRescorer(CandidateClassifier(), max_candidates=0)
    with pytest.raises(ValueError, match="min_score"):
        CandidateRescorer(CandidateClassifier(), min_score=1.5)
    with pytest.raises(ValueError, match=r"results: expected one dict per image \(1\), got 0"):
        CandidateRescorer(CandidateClassifier())([torch.zeros(3, 8, 8)], [])
    with pytest.raises(ValueError, match="rescorer: expected 'default', None"):
        resolve_rescorer(3)


# ---------------------------------------------------------------------------------------------- dihedral views
def test_dihedral_views_of_a_two_by_two_crop_by_hand(device):
    # [[a, b], [c, d]] = [[1, 2], [3, 4]]: itself, mirrored left-right, upside down, both (180 degrees), then the
    # transpose [[1, 3], [2, 4]] and its mirror, upside-down and 180-degree views
    x = torch.tensor([[1.0, 2.0], [3.0, 4.0]], device=device).view(1, 1, 2, 2)
    v = dihedral_views(x, 8)
    assert v.shape == (8, 1, 1, 2, 2) and v.device == x.device and v.dtype == x.dtype
    assert v[:, 0, 0].flatten(1).tolist() == [[1, 2, 3, 4], [2, 1, 4, 3], [3, 4, 1, 2], [4, 3, 2, 1],
                                              [1, 3, 2, 4], [3, 1, 4, 2], [2, 4, 1, 3], [4, 2, 3, 1]]
    assert torch.equal(dihedral_views(x, 2), v[:2]) and torch.equal(dihedral_views(x, 4), v[:4])
    assert torch.equal(dihedral_views(x, 1)[0], x)
    assert dihedral_views(torch.zeros(0, 3, 4, 4), 8).shape == (8, 0, 3, 4, 4)


def test_dihedral_views_are_the_rotations_and_their_mirror_images():
    x = torch.rand(3, 3, 5, 5)
    want = [torch.rot90(y, k, (2, 3)) for y in (x, x.flip(3)) for k in range(4)]
    got = dihedral_views(x, 8)
    for w in want:  # every rotation and mirror image is one of the eight, and the eight are distinct
        assert sum(bool(torch.equal(w, g)) for g in got) == 1


def test_dihedral_views_errors():
    with pytest.raises(ValueError, match=r"views: expected one of \[1, 2, 4, 8\], got 3"):
        dihedral_views(torch.zeros(1, 3, 4, 4), 3)
    with pytest.raises(ValueError, match="views"):
        dihedral_views(torch.zeros(1, 3, 4, 4), True)
    with pytest.raises(ValueError, match=r"crops: expected a Tensor\[K, C, S, S\], got \(1, 3, 4, 5\)"):
        dihedral_views(torch.zeros(1, 3, 4, 5), 2)
    with pytest.raises(ValueError, match=r"views: expected one of \[1, 2, 4, 8\], got 16"):
        CandidateRescorer(CandidateClassifier(), views=16)


class _Corner(CandidateClassifier):
    """p(class 1) = the mean brightness of the crop's rows in its top half, columns in its left quarter: not the
    same in every view."""

    def forward(self, crops, log_side):
        s = crops.shape[-1]
        b = crops[:, :, :s // 2, :s // 4].mean(dim=(1, 2, 3)).clamp(1e-4, 1 - 1e-4)
        p = torch.full((len(crops), 6), 1e-6)
        p[:, 0], p[:, 1] = 1 - b, b
        return p.log()


@pytest.mark.parametrize("views, want", [(1, 1.0), (2, 0.5), (4, 0.25), (8, 0.3125)])
def test_rescorer_averages_the_classifier_over_the_views(views, want):
    # a 32 px frame whose box's window is the whole frame (16 px box, context 2), so the crop is the frame itself;
    # bright: rows 0-15, columns 0-23. The classifier's region (rows 0-15, columns 0-7) in each view, by hand:
    # itself all bright (1); mirrored (bright columns 8-31), upside down (rows 16-31), 180 degrees: 0; transposed
    # (rows 0-23, columns 0-15) 1, its mirror (columns 16-31) 0, upside down (rows 8-31) 0.5, 180 degrees 0.
    # Means: 1, 1 / 2, 1 / 4, 2.5 / 8.
    img = torch.zeros(3, 32, 32)
    img[:, :16, :24] = 1.0
    rescorer = CandidateRescorer(_Corner(), weight=1.0, views=views)
    (out,) = rescorer([img], [_res([[8, 8, 24, 24]], [0.5], [1])])
    assert out["scores"].tolist() == pytest.approx([want], abs=1e-3)
    (empty,) = rescorer([img], [_res([], [], [])])
    assert empty["scores"].shape == (0,)


def test_classifier_shapes_and_errors():
    net = CandidateClassifier().eval()
    out = net(torch.rand(5, 3, 32, 32), torch.rand(5))
    assert out.shape == (5, 6)
    with pytest.raises(ValueError, match=r"crops: expected a Tensor\[K, 3, 32, 32\]"):
        net(torch.rand(5, 3, 16, 16), torch.rand(5))
    with pytest.raises(ValueError, match=r"log_side: expected a Tensor\[5\]"):
        net(torch.rand(5, 3, 32, 32), torch.rand(4))
    with pytest.raises(ValueError, match="crop_size: expected a multiple of 4"):
        RescorerConfig(crop_size=30)


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    net = CandidateClassifier(RescorerConfig(widths=(4, 8, 8), hidden=8)).eval()
    path = save_rescorer(tmp_path / "r.pt", CandidateRescorer(net, weight=0.3, probability="object",
                                                              operating_threshold=0.45, min_score=0.15, views=4),
                        meta={"note": "test"})
    r = load_rescorer(path)
    assert r.weight == 0.3 and r.classifier.config == net.config
    assert r.probability == "object" and r.operating_threshold == 0.45 and r.min_score == 0.15 and r.views == 4
    assert r.track_threshold is None and load_rescorer(path, track_threshold=0.4).track_threshold == 0.4
    tracked = save_rescorer(tmp_path / "t.pt", CandidateRescorer(net, operating_threshold=0.6, track_threshold=0.55))
    assert load_rescorer(tracked).track_threshold == 0.55 and load_rescorer(tracked).operating_threshold == 0.6
    with pytest.raises(ValueError, match="track_threshold: expected"):
        CandidateRescorer(net, track_threshold=1.2)
    assert r.refine_min == 0.0 and load_rescorer(path, refine_min=0.1).refine_min == 0.1
    assert load_rescorer(path, views=8).views == 8
    x, s = torch.rand(3, 3, 32, 32), torch.rand(3)
    assert torch.allclose(r.classifier(x, s), net(x, s))
    assert load_rescorer(path, weight=0.7).weight == 0.7
    assert isinstance(resolve_rescorer(str(path)), CandidateRescorer)
    with pytest.raises(FileNotFoundError):
        load_rescorer(tmp_path / "missing.pt")


def test_auto_is_the_shipped_rescorer_only_with_the_shipped_detector(tmp_path):
    from maritime_sod.models.checkpoint import default_weights_path
    from maritime_sod.models.rescore import (auto_rescorer, describe_rescorer, is_shipped_detector,
                                             rescorer_from_name)

    assert is_shipped_detector(None) and is_shipped_detector(str(default_weights_path()))
    assert not is_shipped_detector(tmp_path / "mine.pt") and not is_shipped_detector(torch.nn.Linear(1, 1))
    assert auto_rescorer("auto", None) == "default" and auto_rescorer("auto", tmp_path / "mine.pt") is None
    assert auto_rescorer(None, None) is None and auto_rescorer("x.pt", tmp_path / "mine.pt") == "x.pt"
    shipped = rescorer_from_name("auto", None)
    assert isinstance(shipped, CandidateRescorer) and describe_rescorer("auto", shipped) == "shipped"
    # the shipped file stores min_score 0.2, the documented default (<= (0.56 - 0.35) / 0.65 = 0.323: the boxes
    # above its track threshold 0.56 and its operating threshold exact)
    assert shipped.min_score == 0.2 and shipped.weight == 0.35
    lowest = min(shipped.operating_threshold, shipped.track_threshold)
    assert shipped.min_score <= (lowest - shipped.weight) / (1 - shipped.weight)
    assert rescorer_from_name("auto", str(tmp_path / "mine.pt")) is None
    # the record says why "auto" is off with another detector
    assert describe_rescorer("auto", None) == "off (auto: the detector is not the shipped one)"
    assert rescorer_from_name("none", None) is None and describe_rescorer("none", None) == "off"
    with pytest.raises(FileNotFoundError, match="no such file 'nope.pt' \\(expected auto, none, default or a"):
        rescorer_from_name("nope.pt", None)
    with pytest.raises(ValueError, match="'auto' depends on the detector"):
        resolve_rescorer("auto")


def test_a_byte_identical_copy_of_the_shipped_detector_is_the_shipped_detector(tmp_path):
    import shutil

    from maritime_sod.models.checkpoint import default_weights_path
    from maritime_sod.models.rescore import auto_rescorer, is_shipped_detector

    copy = tmp_path / "copy.pt"
    shutil.copyfile(default_weights_path(), copy)
    assert is_shipped_detector(copy) and auto_rescorer("auto", str(copy)) == "default"
    # one byte changed (same size): another detector, so no rescorer
    data = bytearray(copy.read_bytes())
    data[-1] ^= 0xFF
    changed = tmp_path / "changed.pt"
    changed.write_bytes(bytes(data))
    assert not is_shipped_detector(changed) and auto_rescorer("auto", changed) is None
    # a folder or a missing file is not the shipped detector either
    assert not is_shipped_detector(tmp_path) and not is_shipped_detector(tmp_path / "missing.pt")


def test_assembled_pipelines_turn_the_shipped_rescorer_on_for_the_shipped_detector_only(tmp_path):
    from maritime_sod.models import build_detector, save_checkpoint
    from maritime_sod.models.pipeline import build_field_detector
    from maritime_sod.video import build_video_detector

    tiny_checkpoint = save_checkpoint(tmp_path / "mine.pt", build_detector("fcos_tiny"))

    field = build_field_detector()
    assert isinstance(field.detector.rescorer, CandidateRescorer)
    assert field.score_threshold == field.detector.rescorer.operating_threshold
    assert build_field_detector(rescorer=None).detector.rescorer is None
    assert build_field_detector(tiny_checkpoint).detector.rescorer is None  # another detector: off
    video, operating = build_video_detector()
    shipped = video.rescorer
    assert isinstance(shipped, CandidateRescorer)
    assert operating == (shipped.operating_threshold if shipped.track_threshold is None else shipped.track_threshold)
    # a rescorer's track threshold comes before its operating threshold; without one, the operating threshold
    both = CandidateRescorer(shipped.classifier, operating_threshold=0.6, track_threshold=0.55)
    assert build_video_detector(rescorer=both)[1] == 0.55
    only = CandidateRescorer(shipped.classifier, operating_threshold=0.6)
    assert build_video_detector(rescorer=only)[1] == 0.6
    assert build_video_detector(tiny_checkpoint)[0].rescorer is None


# ------------------------------------------------------------------------------------------------- labels, mining
def test_label_candidates_by_hand(device):
    gt = torch.tensor([[0, 0, 10, 10], [20, 20, 30, 30], [50, 50, 60, 60]], device=device, dtype=torch.float32)
    gl = torch.tensor([1, 2, 0], device=device)  # the third is an ignored region
    boxes = torch.tensor([[0, 0, 10, 8],      # IoU 0.8 with the swimmer -> 1
                          [20, 20, 30, 24],   # IoU 0.4 with the boat -> ignored
                          [20, 20, 30, 22],   # IoU 0.2 -> background
                          [50, 50, 60, 60],   # on the ignored region -> ignored
                          [80, 80, 90, 90]],  # nothing -> background
                         device=device, dtype=torch.float32)
    assert label_candidates(boxes, gt, gl).cpu().tolist() == [1, -1, 0, -1, 0]
    assert label_candidates(boxes, gt[:0], gl[:0]).cpu().tolist() == [0] * 5
    with pytest.raises(ValueError, match="negative_iou: expected <= positive_iou"):
        label_candidates(boxes, gt, gl, positive_iou=0.3, negative_iou=0.4)


def test_jitter_boxes_keeps_boxes_near_and_zero_noise_is_identity():
    boxes = torch.tensor([[10.0, 10, 30, 20]])
    same = jitter_boxes(boxes, copies=3, scale_sigma=0.0, shift_sigma=0.0)
    assert same.tolist() == [[10.0, 10, 30, 20]] * 3
    g = torch.Generator().manual_seed(0)
    out = jitter_boxes(boxes, copies=200, generator=g)
    from torchvision.ops import box_iou
    assert out.shape == (200, 4) and float(box_iou(out, boxes).median()) > 0.6
    assert jitter_boxes(torch.zeros(0, 4)).shape == (0, 4)


def _toy_task(frame, n):
    """`n` frames of `frame(k) -> (image, detector boxes, ground-truth boxes)` as `mine_candidates` takes them, and
    a stub pipeline that returns frame k's detector boxes (score 0.5, class 1) at its k-th call (`calls`)."""
    frames, dets = [], {}
    for k in range(n):
        img, det, gt = frame(k)
        dets[k] = det
        frames.append((img, None, gt, torch.ones(len(gt), dtype=torch.long), k))
    calls = []

    def pipeline(image, meta):
        k = len(calls)
        calls.append(k)
        return {"boxes": dets[k], "scores": torch.full((len(dets[k]),), 0.5),
                "labels": torch.ones(len(dets[k]), dtype=torch.long)}

    return frames, pipeline, calls


def test_mine_and_train_on_a_toy_task():
    """Bright squares are objects, dark squares clutter: mining labels them and a short training separates them."""
    def frame(k):
        img = torch.full((3, 96, 96), 0.3)
        gt, det = [], []
        for j in range(4):
            x, y = 8 + 22 * j, 8 + 40 * (k % 2)
            bright = (j + k) % 2 == 0
            img[:, y:y + 10, x:x + 10] = 1.0 if bright else 0.0
            det.append([x, y, x + 10, y + 10])
            if bright:
                gt.append([x, y, x + 10, y + 10])
        return img, torch.tensor(det, dtype=torch.float32), torch.tensor(gt, dtype=torch.float32).reshape(-1, 4)

    frames, pipeline, calls = _toy_task(frame, 12)

    mined = mine_candidates(pipeline, frames, gt_copies=1, seed=0)
    assert len(calls) == 12
    # per frame: 4 candidates (2 objects, 2 clutter) + 1 jittered copy of each of the 2 objects
    assert mined["crops"].shape == (72, 3, 32, 32) and mined["crops"].dtype == torch.uint8
    det_rows = mined["scores"] >= 0
    assert int(det_rows.sum()) == 48 and int((mined["labels"][det_rows] == 1).sum()) == 24
    assert int((mined["labels"][det_rows] == 0).sum()) == 24
    both = merge_mined([mined, mined])
    assert both["labels"].shape == (144,)
    net = train_classifier(both, RescorerConfig(widths=(4, 8, 8), hidden=8), epochs=20, batch_size=32, lr=1e-2,
                           seed=0)
    with torch.inference_mode():
        p = net(mined["crops"].float() / 255.0, mined["log_side"]).softmax(1)
    truth = mined["labels"]
    accuracy = float((p.argmax(1) == truth).float().mean())
    assert accuracy >= 0.9, accuracy


def test_train_classifier_errors():
    mined = {"crops": torch.zeros(2, 3, 16, 16, dtype=torch.uint8), "log_side": torch.zeros(2),
             "labels": torch.tensor([0, 1]), "scores": torch.zeros(2), "image_ids": torch.zeros(2, dtype=torch.long)}
    with pytest.raises(ValueError, match=r"mined: expected crops of 32 px"):
        train_classifier(mined)
    with pytest.raises(ValueError, match="sets: expected at least one mined set"):
        merge_mined([])
    with pytest.raises(ValueError, match=r"sets\[0\]: expected the keys"):
        merge_mined([{"crops": torch.zeros(0)}])
    old = {**mined, "crops": torch.zeros(2, 3, 32, 32, dtype=torch.uint8)}  # mined before the match keys
    with pytest.raises(ValueError, match="mined: part boxes and a box head need the keys"):
        train_classifier(old, part_cover=0.7)
    with pytest.raises(ValueError, match="mined: part boxes and a box head need the keys"):
        train_classifier(old, RescorerConfig(box_head=True))
    matched = {**old, "match_iou": torch.zeros(2), "match_cover": torch.zeros(2),
               "match_class": torch.zeros(2, dtype=torch.long), "box_deltas": torch.zeros(2, 4)}
    assert set(merge_mined([matched, old])) == set(old)  # the match keys only when every set has them
    assert "box_deltas" in merge_mined([matched, matched])
    with pytest.raises(ValueError, match="part_cover"):
        train_classifier(matched, part_cover=1.5)
    with pytest.raises(ValueError, match="box_head"):
        RescorerConfig(box_head="yes")


# ------------------------------------------------------------------------------------------------- in the pipeline
def test_altitude_aware_detector_runs_the_rescorer_last():
    img = torch.zeros(3, 64, 64)
    img[:, 10:20, 10:20] = 1.0
    sliced = SlicedDetector(BrightBoxModel(), tile_size=64, overlap=0.0)
    plain = AltitudeAwareDetector(sliced, policy=dss_policy("none"), size_prior=None, verifier=None)
    rescored = AltitudeAwareDetector(sliced, policy=dss_policy("none"), size_prior=None, verifier=None,
                                     rescorer=CandidateRescorer(_Fixed([0.0, 0.2, 0, 0, 0, 0.8]), weight=0.5))
    (a,) = plain([img])
    (b,) = rescored([img])
    assert len(a["scores"]) >= 1 and torch.equal(a["boxes"], b["boxes"])
    lab = a["labels"].long()
    expected = 0.5 * a["scores"] + 0.5 * torch.tensor([0.0, 0.2, 0, 0, 0, 0.8])[lab]
    assert torch.allclose(b["scores"], expected, atol=1e-5)
    assert math.isfinite(float(b["scores"].sum()))


# ------------------------------------------------------------------------------------------------ box refinement
def test_box_deltas_by_hand_and_round_trip(device):
    boxes = torch.tensor([[10.0, 10.0, 20.0, 20.0], [10.0, 10.0, 20.0, 20.0]], device=device)
    targets = torch.tensor([[8.0, 6.0, 24.0, 22.0], [8.0, 6.0, 24.0, 22.0]], device=device)
    windows = torch.tensor([[0, 0, 40, 40], [0, 0, 40, 20]], device=device)  # the second: 40 wide, 20 high
    d = encode_box_deltas(boxes, targets, windows)
    # (8 - 10) / 40, (6 - 10) / 40, (24 - 20) / 40, (22 - 20) / 40; the second's y offsets over 20
    assert d.flatten().tolist() == pytest.approx([-0.05, -0.1, 0.1, 0.05, -0.05, -0.2, 0.1, 0.1])
    assert torch.allclose(decode_box_deltas(boxes, d, windows), targets)
    # corners that cross meet at their mean: x1 10 + 0.5 * 40 = 30 > x2 20 + 0 -> both 25
    crossed = decode_box_deltas(boxes[:1], torch.tensor([[0.5, 0.0, 0.0, 0.0]], device=device), windows[:1])
    assert crossed.tolist() == [[25.0, 10.0, 25.0, 20.0]]
    assert encode_box_deltas(boxes[:0], targets[:0], windows[:0]).shape == (0, 4)


def _unit_box_ops(box, op):
    """A box of the unit square after the crop's mirror ("x"), flip ("y") or transpose ("t"), from its corners."""
    x1, y1, x2, y2 = box
    if op == "x":
        return [1 - x2, y1, 1 - x1, y2]
    if op == "y":
        return [x1, 1 - y2, x2, 1 - y1]
    return [y1, x1, y2, x2]


@pytest.mark.parametrize("op, fn", [("x", mirror_x_deltas), ("y", mirror_y_deltas), ("t", transpose_deltas)])
def test_delta_maps_follow_the_boxes(op, fn):
    torch.manual_seed(0)

    def unit_box():  # x1 <= x2, y1 <= y2 in the unit square
        (x1, x2), (y1, y2) = torch.rand(2).sort()[0], torch.rand(2).sort()[0]
        return torch.stack([x1, y1, x2, y2])

    for _ in range(20):
        b, g = unit_box(), unit_box()
        want = torch.tensor(_unit_box_ops(g.tolist(), op)) - torch.tensor(_unit_box_ops(b.tolist(), op))
        assert torch.allclose(fn((g - b)[None])[0], want, atol=1e-6)


def _bright_box(crop):
    """x1, y1, x2, y2 of the bright pixels of a Tensor[3, S, S], in units of S."""
    ys, xs = (crop[0] > 0.5).nonzero(as_tuple=True)
    s = crop.shape[-1]
    return torch.tensor([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=torch.float32) / s


def test_dihedral_box_deltas_map_each_view_back():
    # a bright rectangle in a 16 px crop whose candidate is the whole crop: its deltas are the rectangle - (0, 0, 1,
    # 1); measured in every view and mapped back, they are the crop's own
    crop = torch.zeros(1, 3, 16, 16)
    crop[:, :, 2:7, 3:12] = 1.0  # rows 2-6, columns 3-11
    whole = torch.tensor([0.0, 0.0, 1.0, 1.0])
    want = _bright_box(crop[0]) - whole
    for v, view in enumerate(dihedral_views(crop, 8)):
        seen = (_bright_box(view[0]) - whole)[None]
        assert torch.allclose(dihedral_box_deltas(seen, v)[0], want), v
    with pytest.raises(ValueError, match="view: expected 0..7, got 8"):
        dihedral_box_deltas(seen, 8)


def test_augment_crops_moves_the_deltas_with_the_crop():
    crop = torch.zeros(1, 3, 16, 16)
    crop[:, :, 2:7, 3:12] = 1.0
    whole = torch.tensor([0.0, 0.0, 1.0, 1.0])
    d = (_bright_box(crop[0]) - whole)[None]
    seen = set()
    for seed in range(40):
        x, dd = augment_crops(crop.clone(), torch.Generator().manual_seed(seed), d.clone())
        assert torch.allclose(dd[0], _bright_box(x[0]) - whole), seed
        seen.add(tuple(dd[0].tolist()))
    assert len(seen) == 8  # every view of the eight turns up
    x, none = augment_crops(crop.clone(), torch.Generator().manual_seed(0))
    assert none is None and x.shape == crop.shape


def test_match_candidates_and_part_box_labels_by_hand():
    gt = torch.tensor([[0.0, 0.0, 10.0, 10.0], [50.0, 50.0, 60.0, 60.0], [20.0, 0.0, 30.0, 10.0]])
    gl = torch.tensor([2, 1, 0])  # the third is an ignored region, not an object
    boxes = torch.tensor([[0.0, 0.0, 5.0, 5.0],     # a quarter of object 0: IoU 0.25, all inside
                          [50.0, 50.0, 60.0, 60.0],  # object 1 itself
                          [20.0, 0.0, 30.0, 10.0],   # on the ignored region only: no match
                          [5.0, 0.0, 15.0, 10.0]])   # half over object 0: IoU 50 / 150, half inside
    windows = torch.tensor([[0, 0, 20, 20], [40, 40, 70, 70], [10, 0, 40, 30], [0, 0, 20, 20]])
    m = match_candidates(boxes, gt, gl, windows)
    assert m["match_iou"].tolist() == pytest.approx([0.25, 1.0, 0.0, 1 / 3])
    assert m["match_cover"].tolist() == pytest.approx([1.0, 1.0, 0.0, 0.5])
    assert m["match_class"].tolist() == [2, 1, 0, 2]
    assert m["box_deltas"][0].tolist() == pytest.approx([0.0, 0.0, 0.25, 0.25])  # (10 - 5) / 20
    assert m["box_deltas"][1].tolist() == [0.0, 0.0, 0.0, 0.0]
    assert torch.isnan(m["box_deltas"][2]).all()
    labels = label_candidates(boxes, gt, gl)
    assert labels.tolist() == [0, 1, -1, -1]  # the ignored region's box: IoU 1 with it -> ignored
    assert part_box_labels(labels, m["match_iou"], m["match_cover"], m["match_class"]).tolist() == [2, 1, -1, -1]
    # the half box is not a part box (half inside < 0.7), nor is the quarter with part_iou above its IoU
    assert part_box_labels(labels, m["match_iou"], m["match_cover"], m["match_class"],
                           part_iou=0.3).tolist() == [0, 1, -1, -1]
    empty = match_candidates(boxes[:0], gt, gl, windows[:0])
    assert empty["box_deltas"].shape == (0, 4) and empty["match_class"].shape == (0,)


class _Shift(CandidateClassifier):
    """A box head that moves every box's x1 left by a quarter of its window; p(class 1) = 0.8."""

    def __init__(self):
        super().__init__(RescorerConfig(widths=(4, 8, 8), hidden=8, box_head=True))

    def predict(self, crops, log_side):
        p = torch.full((len(crops), 6), 1e-6)
        p[:, 0], p[:, 1] = 0.2, 0.8
        d = torch.zeros(len(crops), 4)
        d[:, 0] = -0.25
        return p.log(), d


def test_rescorer_refines_the_looked_at_boxes_and_merges_the_ones_that_meet():
    rescorer = CandidateRescorer(_Shift(), weight=0.5, max_candidates=2)
    assert rescorer.refine_boxes
    img = torch.zeros(3, 100, 100)
    # boxes 0 (x 40-50) and 1 (x 44-54) overlap at IoU 60 / 140 = 0.43; both are 10 px, so their windows are 20
    # px and x1 moves 5 px left: 35 and 39, and they overlap at IoU 110 / 190 = 0.58. Box 2 is not looked at (the
    # third best) and stays.
    res = _res([[40, 40, 50, 50], [44, 40, 54, 50], [0, 0, 4, 4]], [0.9, 0.7, 0.3], [1, 1, 1])
    res["extra"] = torch.tensor([10, 11, 12])
    (out,) = rescorer([img], [res])
    # fused: (0.9 + 0.8) / 2 = 0.85, (0.7 + 0.8) / 2 = 0.75, 0.3 / 2; IoU 0.58 > 0.5: box 1 merged into box 0
    assert out["boxes"].tolist() == [[35.0, 40.0, 50.0, 50.0], [0.0, 0.0, 4.0, 4.0]]
    assert out["scores"].tolist() == pytest.approx([0.85, 0.15], abs=1e-5)
    assert out["labels"].tolist() == [1, 1] and out["extra"].tolist() == [10, 12]
    kept = CandidateRescorer(_Shift(), weight=0.5, max_candidates=2, nms_iou=0.6)([img], [res])[0]
    assert kept["boxes"].tolist() == [[35.0, 40.0, 50.0, 50.0], [39.0, 40.0, 54.0, 50.0], [0.0, 0.0, 4.0, 4.0]]
    # refine_min: the head's move of a quarter window is below 0.3 (the boxes stay), not below 0.25 (they move)
    still = CandidateRescorer(_Shift(), weight=0.5, max_candidates=2, refine_min=0.3)([img], [res])[0]
    assert torch.equal(still["boxes"], res["boxes"])
    moved = CandidateRescorer(_Shift(), weight=0.5, max_candidates=2, refine_min=0.25)([img], [res])[0]
    assert moved["boxes"].tolist() == out["boxes"].tolist()
    scores_only = CandidateRescorer(_Shift(), weight=0.5, max_candidates=2, refine_boxes=False)([img], [res])[0]
    assert torch.equal(scores_only["boxes"], res["boxes"])
    with pytest.raises(ValueError, match="refine_boxes: True needs a classifier with a box head"):
        CandidateRescorer(CandidateClassifier(), refine_boxes=True)
    with pytest.raises(ValueError, match="nms_iou"):
        CandidateRescorer(_Shift(), nms_iou=0.0)


def test_box_head_learns_to_grow_part_boxes_on_a_toy_task():
    """Bright 12 px squares; the detector boxes their top-left quarter. With the part boxes labelled as the
    objects, the box head learns to move them to the whole square."""
    from torchvision.ops import box_iou

    def frame(k):
        img = torch.full((3, 96, 96), 0.3)
        gt, det = [], []
        for j in range(3):
            x, y = 10 + 28 * j + (k % 3), 10 + 40 * (k % 2) + (k % 4)
            img[:, y:y + 12, x:x + 12] = 1.0
            gt.append([x, y, x + 12, y + 12])
            det.append([x, y, x + 6, y + 6])
        return img, torch.tensor(det, dtype=torch.float32), torch.tensor(gt, dtype=torch.float32)

    frames, pipeline, _ = _toy_task(frame, 16)

    mined = mine_candidates(pipeline, frames, gt_copies=1, seed=0)
    det_rows = mined["scores"] >= 0
    assert (mined["labels"][det_rows] == 0).all()  # IoU 0.25: background as mined
    config = RescorerConfig(widths=(8, 16, 16), hidden=16, box_head=True)
    net = train_classifier(merge_mined([mined] * 4), config, epochs=30, batch_size=32, lr=1e-2, seed=0,
                           part_cover=0.7)
    rescorer = CandidateRescorer(net, weight=1.0, max_candidates=10, min_score=0.0)
    img, det, gt = frame(1)
    (out,) = rescorer([img], [{"boxes": det, "scores": torch.full((3,), 0.5),
                               "labels": torch.ones(3, dtype=torch.long)}])
    assert len(out["boxes"]) == 3
    iou = box_iou(out["boxes"], gt).amax(dim=1)
    assert float(iou.min()) >= 0.6, iou  # from 0.25
    assert float(out["scores"].min()) >= 0.5  # part boxes are now the object


def test_part_boxes_lie_inside_their_box_at_the_drawn_sizes():
    boxes = torch.tensor([[10.0, 20.0, 30.0, 60.0], [0.0, 0.0, 8.0, 8.0]])
    parts = part_boxes(boxes, copies=50, low=0.4, high=0.85, generator=torch.Generator().manual_seed(0))
    assert parts.shape == (100, 4)
    for i, b in enumerate(boxes):
        p = parts[50 * i:50 * (i + 1)]
        assert (p[:, :2] >= b[:2] - 1e-5).all() and (p[:, 2:] <= b[2:] + 1e-5).all()
        share = (p[:, 2:] - p[:, :2]) / (b[2:] - b[:2])
        assert float(share.min()) >= 0.4 - 1e-6 and float(share.max()) <= 0.85 + 1e-6
    assert part_boxes(boxes[:0], 3).shape == (0, 4) and part_boxes(boxes, 0).shape == (0, 4)
    with pytest.raises(ValueError, match="low: expected <= high 0.5, got 0.6"):
        part_boxes(boxes, 2, low=0.6, high=0.5)


def test_mining_without_a_detector_keeps_only_the_copies():
    img = torch.full((3, 64, 64), 0.3)
    img[:, 10:30, 10:30] = 1.0
    gt = torch.tensor([[10.0, 10.0, 30.0, 30.0]])
    frames = [(img, None, gt, torch.tensor([1]), 7)]
    mined = mine_candidates(None, frames, gt_copies=2, part_copies=3, seed=0)
    assert mined["crops"].shape == (5, 3, 32, 32) and (mined["scores"] == -1).all()
    assert (mined["image_ids"] == 7).all()
    # the three part boxes lie inside the object: all of them covered, IoU = their share of its area
    assert mined["match_cover"][2:].tolist() == pytest.approx([1.0, 1.0, 1.0])
    assert (mined["match_class"] == 1).all()


class _ShiftBySide(_Shift):
    """_Shift whose p(class 1) is 0.9 for a box longer than 2 ** 3.5 = 11.3 px, else 0.6."""

    def predict(self, crops, log_side):
        logp, d = super().predict(crops, log_side)
        p = logp.exp()
        p[:, 1] = torch.where(log_side > 3.5, 0.9, 0.6)
        p[:, 0] = 1.0 - p[:, 1]
        return p.log(), d


def test_refine_steps_regress_the_moved_boxes_again_from_their_new_crop():
    img = torch.zeros(3, 100, 100)
    res = _res([[40, 40, 50, 50], [80, 80, 90, 90]], [0.9, 0.1], [1, 1])
    # one step: the 10 px box (window 20) moves x1 by -5 -> 35; its crop is of the 10 px box: p = 0.6
    one = CandidateRescorer(_ShiftBySide(), weight=0.5, max_candidates=1)([img], [res])[0]
    assert one["boxes"][0].tolist() == [35.0, 40.0, 50.0, 50.0]
    assert one["scores"].tolist() == pytest.approx([(0.9 + 0.6) / 2, 0.1 / 2], abs=1e-5)
    # two steps: the 15 px box (window 30) moves by -7.5 -> 27.5, and its probability is its new crop's, 0.9
    two = CandidateRescorer(_ShiftBySide(), weight=0.5, max_candidates=1, refine_steps=2)([img], [res])[0]
    assert two["boxes"].tolist() == [[27.5, 40.0, 50.0, 50.0], [80.0, 80.0, 90.0, 90.0]]  # the other stays
    assert two["scores"].tolist() == pytest.approx([(0.9 + 0.9) / 2, 0.1 / 2], abs=1e-5)
    # three: the 22.5 px box (window 45) by -11.25 -> 16.25
    three = CandidateRescorer(_ShiftBySide(), weight=0.5, max_candidates=1, refine_steps=3)([img], [res])[0]
    assert three["boxes"][0].tolist() == pytest.approx([16.25, 40.0, 50.0, 50.0])
    # a box the first step leaves (refine_min above the move) is not looked at again
    still = CandidateRescorer(_ShiftBySide(), weight=0.5, max_candidates=1, refine_min=0.3,
                              refine_steps=3)([img], [res])[0]
    assert torch.equal(still["boxes"], res["boxes"])
    assert still["scores"].tolist() == pytest.approx([(0.9 + 0.6) / 2, 0.1 / 2], abs=1e-5)
    empty = CandidateRescorer(_ShiftBySide(), refine_steps=2)([img], [_res([], [], [])])[0]
    assert empty["boxes"].shape == (0, 4)
    with pytest.raises(ValueError, match="refine_steps: expected an int >= 1, got 0"):
        CandidateRescorer(_Shift(), refine_steps=0)


def test_refine_steps_is_saved_and_loaded(tmp_path):
    path = save_rescorer(tmp_path / "r.pt", CandidateRescorer(_Shift(), refine_steps=2))
    assert load_rescorer(path).refine_steps == 2 and load_rescorer(path, refine_steps=1).refine_steps == 1
    assert "refine_steps=2" in repr(load_rescorer(path))
