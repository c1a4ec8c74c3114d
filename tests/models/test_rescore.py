"""The candidate re-scoring (maritime_sod.models.rescore and rescore_train): crops, fusion, labels, the module, the
checkpoint, training, and its place in the pipelines. Expected values are worked out by hand from the documented
rules."""
import math

import pytest
import torch

from maritime_sod.models import AltitudeAwareDetector, SlicedDetector
from maritime_sod.models.rescore import (CandidateClassifier, CandidateRescorer, RescorerConfig, box_log_side,
                                         candidate_crops, fuse_class_probability, load_rescorer, resolve_rescorer,
                                         save_rescorer)
from maritime_sod.models.rescore_train import (jitter_boxes, label_candidates, merge_mined, mine_candidates,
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
                                                              operating_threshold=0.45, min_score=0.15),
                        meta={"note": "test"})
    r = load_rescorer(path)
    assert r.weight == 0.3 and r.classifier.config == net.config
    assert r.probability == "object" and r.operating_threshold == 0.45 and r.min_score == 0.15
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
    # the shipped file stores no min_score: the documented default 0.2 (<= 0.256: its threshold's boxes exact)
    assert shipped.min_score == 0.2 and shipped.weight == 0.25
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
    assert isinstance(video.rescorer, CandidateRescorer) and operating == video.rescorer.operating_threshold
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

    frames, dets = [], {}
    for k in range(12):
        img, det, gt = frame(k)
        dets[k] = det
        frames.append((img, None, gt, torch.ones(len(gt), dtype=torch.long), k))
    calls = []

    def pipeline(image, meta):
        k = len(calls)
        calls.append(k)
        return {"boxes": dets[k], "scores": torch.full((4,), 0.5), "labels": torch.ones(4, dtype=torch.long)}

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
