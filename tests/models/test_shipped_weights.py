"""Accuracy regression guard for the shipped detector weights (maritime_sod/weights/detector.pt) and rescorer.

Three fixed synthetic 1920 x 1080 frames (DJI M210 1080p camera at 20, 35 and 50 m, calm sea, 12 objects each:
35 objects were placed) through the sliced detector of the benchmark (640 px tiles, 20 % overlap, NMS IoU 0.5,
score >= 0.05). With the weights shipped when this test was written the frames give AP50 0.276 (COCO, 5 classes)
and a class-agnostic recall of 29 of 35 objects (0.83) at IoU 0.5 and score >= 0.1. The floors are far below
(AP50 0.12, recall 0.5), so a better detector passes them too, while a broken checkpoint, a wrong class mapping,
a normalisation or box-mapping bug, or a much weaker retrained detector does not.
"""
import pytest
import torch

from maritime_sod.classes import coco_categories
from maritime_sod.data.synthetic import render_scene
from maritime_sod.eval import evaluate_coco
from maritime_sod.models import SlicedDetector, load_detector
from maritime_sod.tiling import box_iou, xyxy_to_xywh

FRAMES = (("dji_m210_1080p", 20.0, 11), ("dji_m210_1080p", 35.0, 12), ("dji_m210_1080p", 50.0, 13))
AP50_FLOOR = 0.12
RECALL_FLOOR = 0.5


@pytest.fixture(scope="module")
def frames_and_predictions():
    frames = [render_scene(cam, alt, seed=seed, num_objects=12, sea_condition="calm_blue") for cam, alt, seed in FRAMES]
    detector = SlicedDetector(load_detector(), tile_size=640, overlap=0.2, batch_size=8, merge="nms",
                              match_metric="iou", score_threshold=0.05)
    outs = detector([torch.from_numpy(image).permute(2, 0, 1).contiguous() for image, _ in frames])
    return frames, outs


def test_ap50_on_fixed_frames_stays_above_the_floor(frames_and_predictions):
    frames, outs = frames_and_predictions
    images, gts, dets = [], [], []
    for i, ((image, anns), out) in enumerate(zip(frames, outs), start=1):
        images.append({"id": i, "width": image.shape[1], "height": image.shape[0], "file_name": f"{i}.jpg"})
        for a in anns:
            x, y, w, h = xyxy_to_xywh(torch.tensor([a["bbox"]]))[0].tolist()
            gts.append({"id": len(gts) + 1, "image_id": i, "category_id": a["category_id"], "bbox": [x, y, w, h],
                        "area": w * h, "iscrowd": 0})
        for box, score, label in zip(xyxy_to_xywh(out["boxes"]).tolist(), out["scores"].tolist(),
                                     out["labels"].tolist()):
            dets.append({"image_id": i, "category_id": label, "bbox": box, "score": score})
    assert len(gts) >= 30  # the scenes were drawn as described in the module docstring
    metrics = evaluate_coco({"images": images, "annotations": gts, "categories": coco_categories()}, dets)
    assert metrics["AP50"] >= AP50_FLOOR, metrics["AP50"]


def test_most_objects_are_found(frames_and_predictions):
    frames, outs = frames_and_predictions
    found = total = 0
    for (_, anns), out in zip(frames, outs):
        gt = torch.tensor([a["bbox"] for a in anns])
        iou = box_iou(gt, out["boxes"][out["scores"] >= 0.1])
        found += int((iou.max(1).values >= 0.5).sum()) if iou.shape[1] else 0
        total += len(anns)
    assert found / total >= RECALL_FLOOR, (found, total)


def test_shipped_rescorer_tells_the_detectors_true_boxes_from_its_false_ones(frames_and_predictions):
    """The shipped candidate classifier (maritime_sod/weights/rescorer.pt) on the detector's boxes of the same
    frames: its probability of the box's class is higher on average for boxes that match an object of that class
    (IoU >= 0.5) than for the others, and it loads with the settings it was shipped with."""
    from maritime_sod.models.rescore import load_rescorer

    rescorer = load_rescorer()
    assert rescorer.weight == 0.35 and rescorer.probability == "class"
    assert rescorer.operating_threshold is not None and 0.05 < rescorer.operating_threshold < 1.0
    # round 15: tracks start at the track threshold chosen on the validation flights, below the frames' F1 point
    assert rescorer.track_threshold == 0.56 < rescorer.operating_threshold
    frames, outs = frames_and_predictions
    true_p, false_p = [], []
    for (image, anns), out in zip(frames, outs):
        keep = out["scores"] >= 0.1
        boxes, labels = out["boxes"][keep], out["labels"][keep]
        (p,) = rescorer.probabilities([torch.from_numpy(image).permute(2, 0, 1).contiguous()], [boxes])
        p_label = p.gather(1, labels[:, None].long())[:, 0]
        gt = torch.tensor([a["bbox"] for a in anns])
        gl = torch.tensor([a["category_id"] for a in anns])
        iou = box_iou(boxes, gt)
        hit = ((iou >= 0.5) & (labels[:, None] == gl[None, :])).any(dim=1)
        true_p.append(p_label[hit])
        false_p.append(p_label[~hit])
    t, f = torch.cat(true_p), torch.cat(false_p)
    assert len(t) >= 10 and len(f) >= 10
    assert float(t.mean()) > float(f.mean()) + 0.2, (float(t.mean()), float(f.mean()))


def test_shipped_rescorer_grows_part_boxes_towards_their_objects(frames_and_predictions):
    """The shipped rescorer's box head (round 13): boxes of the top-left 60 % of each object (IoU 0.36 with it,
    what the detector's boxes of a swimmer's visible body look like) come out closer to the object on average, and
    the boxes it is not sure to move stay where they are (`refine_min`)."""
    from maritime_sod.models.rescore import load_rescorer

    rescorer = load_rescorer()
    assert rescorer.refine_boxes and rescorer.classifier.config.box_head and 0.0 < rescorer.refine_min < 0.5
    frames, _ = frames_and_predictions
    before, after = [], []
    for image, anns in frames:
        gt = torch.tensor([a["bbox"] for a in anns], dtype=torch.float32)
        part = torch.cat([gt[:, :2], gt[:, :2] + 0.6 * (gt[:, 2:] - gt[:, :2])], dim=1)
        ((_, refined),) = rescorer.predictions([torch.from_numpy(image).permute(2, 0, 1).contiguous()], [part])
        before.append(box_iou(part, gt).diagonal())
        after.append(box_iou(refined, gt).diagonal())
    b, a = torch.cat(before), torch.cat(after)
    assert torch.allclose(b, torch.full_like(b, 0.36), atol=1e-4)
    # when written: IoU 0.36 -> 0.76 on average, 34 of the 35 boxes closer
    assert float(a.mean()) > float(b.mean()) + 0.2, (float(b.mean()), float(a.mean()))
    assert float((a > b).float().mean()) >= 0.8
