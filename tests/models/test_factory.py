"""maritime_sod.models.factory: presets, torchvision interface, no input rescaling."""
import pytest
import torch
from torchvision.models.detection import FCOS

from maritime_sod.classes import NUM_CLASSES
from maritime_sod.models import (DETECTOR_PRESETS, NativeScaleTransform, build_detector, get_detector_config)


@pytest.mark.parametrize("name", sorted(DETECTOR_PRESETS))
def test_each_preset_follows_the_torchvision_interface(name):
    torch.manual_seed(0)
    model = build_detector(name)
    assert isinstance(model, FCOS)
    assert isinstance(model.transform, NativeScaleTransform)
    assert model.head.classification_head.num_classes == NUM_CLASSES
    # training: losses from images + targets
    model.train()
    targets = [{"boxes": torch.tensor([[10.0, 12.0, 18.0, 20.0]]), "labels": torch.tensor([1])}]
    losses = model([torch.rand(3, 64, 64)], targets)
    assert set(losses) == {"classification", "bbox_regression", "bbox_ctrness"}
    assert all(torch.isfinite(v) for v in losses.values())
    # eval: list of dicts in input pixels
    model.eval()
    with torch.inference_mode():
        out = model([torch.rand(3, 64, 96), torch.rand(3, 40, 32)])
    assert len(out) == 2
    for o, (h, w) in zip(out, [(64, 96), (40, 32)]):
        assert set(o) == {"boxes", "scores", "labels"}
        assert o["boxes"].shape[1] == 4 and o["labels"].dtype == torch.int64
        if len(o["boxes"]):
            assert float(o["boxes"][:, 2].max()) <= w and float(o["boxes"][:, 3].max()) <= h


def test_finest_level_has_stride_4_and_small_anchors():
    model = build_detector("fcos_tiny")
    feats = model.backbone(torch.rand(1, 3, 64, 64))
    assert [f.shape[-1] for f in feats.values()] == [16, 8, 4, 2]  # strides 4, 8, 16, 32
    assert model.anchor_generator.sizes == ((4,), (8,), (16,), (32,))


def test_no_input_rescaling():
    model = build_detector("fcos_tiny").eval()
    image = torch.rand(3, 60, 100)
    images, _ = model.transform([image])
    assert images.image_sizes == [(60, 100)]
    mean = torch.tensor(model.transform.image_mean)[:, None, None]
    std = torch.tensor(model.transform.image_std)[:, None, None]
    torch.testing.assert_close(images.tensors[0, :, :60, :100], (image - mean) / std)
    # 640 tile: not upsampled to torchvision's min_size=800
    big, _ = model.transform([torch.rand(3, 640, 640)])
    assert tuple(big.tensors.shape[-2:]) == (640, 640)
    model.score_thresh = 0.0
    with torch.inference_mode():
        out = model([image])[0]
    assert len(out["boxes"]) > 0
    assert float(out["boxes"][:, [0, 2]].max()) <= 100 and float(out["boxes"][:, [1, 3]].max()) <= 60


def test_overrides_and_postprocessing_settings():
    model = build_detector("fcos_tiny", score_thresh=0.3, nms_thresh=0.4, detections_per_img=500, fpn_channels=16)
    assert (model.score_thresh, model.nms_thresh, model.detections_per_img) == (0.3, 0.4, 500)
    assert model.backbone.out_channels == 16
    assert model.maritime_sod_config == {"preset": "fcos_tiny", "num_classes": NUM_CLASSES,
                                         "overrides": {"score_thresh": 0.3, "nms_thresh": 0.4,
                                                       "detections_per_img": 500, "fpn_channels": 16}}
    assert get_detector_config("fcos_tiny", strides=[4, 8]).strides == (4, 8)


def test_bad_names_and_values():
    with pytest.raises(ValueError, match=r"name: expected one of \['fcos_resnet18', 'fcos_small', 'fcos_tiny'\]"):
        build_detector("yolo")
    with pytest.raises(ValueError, match="overrides: expected fields of DetectorConfig"):
        build_detector("fcos_tiny", colour="red")
    with pytest.raises(ValueError, match="num_classes: expected an int >= 2, got 1"):
        build_detector("fcos_tiny", num_classes=1)
    with pytest.raises(ValueError, match="strides: expected a subset of"):
        build_detector("fcos_tiny", strides=(2, 4))
    with pytest.raises(ValueError, match=r"widths/depths: expected at least 5 stages for strides \[4, 8, 16, 32\]"):
        build_detector("fcos_tiny", widths=(8, 16, 16, 16), depths=(0, 0, 0, 0))


def test_quality_focal_loss_by_hand():
    from maritime_sod.models import quality_focal_loss

    # logit 0: p = 0.5. Target 0.8: BCE = -(0.8 ln 0.5 + 0.2 ln 0.5) = ln 2, factor |0.8 - 0.5|^2 = 0.09.
    # Target 0: BCE = ln 2, factor 0.25. Logit ln 3 (p = 0.75), target 1: BCE = -ln 0.75, factor 0.0625.
    logits = torch.tensor([[0.0, 0.0, float(torch.log(torch.tensor(3.0)))]])
    targets = torch.tensor([[0.8, 0.0, 1.0]])
    ln2 = float(torch.log(torch.tensor(2.0)))
    expected = 0.09 * ln2 + 0.25 * ln2 + 0.0625 * -float(torch.log(torch.tensor(0.75)))
    assert float(quality_focal_loss(logits, targets)) == pytest.approx(expected, rel=1e-6)
    # a score equal to its target costs nothing
    assert float(quality_focal_loss(torch.zeros(2, 3), torch.full((2, 3), 0.5))) == pytest.approx(0.0, abs=1e-9)


def test_quality_focal_head_trains_and_keeps_its_setting_in_the_config():
    torch.manual_seed(0)
    targets = [{"boxes": torch.tensor([[10.0, 12.0, 18.0, 20.0]]), "labels": torch.tensor([1])}]
    image = torch.rand(3, 64, 64)
    losses = {}
    for name in ("focal", "quality_focal"):
        torch.manual_seed(0)
        model = build_detector("fcos_tiny", cls_loss=name).train()
        losses[name] = model([image], targets)
        assert all(torch.isfinite(v) for v in losses[name].values())
    # the same weights: box and centre-ness terms agree, the classification term differs
    assert float(losses["focal"]["bbox_regression"]) == pytest.approx(float(losses["quality_focal"]["bbox_regression"]))
    assert float(losses["focal"]["classification"]) != pytest.approx(float(losses["quality_focal"]["classification"]))
    losses["quality_focal"]["classification"].backward()
    assert model.maritime_sod_config["overrides"] == {"cls_loss": "quality_focal"}
    with pytest.raises(ValueError, match=r"cls_loss: expected one of \['focal', 'quality_focal'\], got 'iou'"):
        build_detector("fcos_tiny", cls_loss="iou")


def test_fcos_scores_by_hand():
    from maritime_sod.models import fcos_scores

    # class probability 0.8 (logit ln 4), centerness 0.25 (logit -ln 3)
    cls = torch.tensor([[float(torch.log(torch.tensor(4.0))), 0.0]])
    ctr = torch.tensor([[-float(torch.log(torch.tensor(3.0)))]])
    assert fcos_scores(cls, ctr).tolist()[0] == pytest.approx([(0.8 * 0.25) ** 0.5, (0.5 * 0.25) ** 0.5], rel=1e-6)
    assert fcos_scores(cls, ctr, 0.0).tolist()[0] == pytest.approx([0.8, 0.5], rel=1e-6)
    assert fcos_scores(cls, ctr, 1.0).tolist()[0] == pytest.approx([0.25, 0.25], rel=1e-6)
    # w = 1/4: 0.8^0.75 * 0.25^0.25
    assert float(fcos_scores(cls, ctr, 0.25)[0, 0]) == pytest.approx(0.8 ** 0.75 * 0.25 ** 0.25, rel=1e-6)
    assert fcos_scores(torch.zeros(0, 6), torch.zeros(0, 1), 0.0).shape == (0, 6)


def _one_location_outputs(cls_prob: float, ctr_prob: float):
    """Head outputs of one image, one level and two locations: location 0 has class 1 at `cls_prob` and centerness
    `ctr_prob`; everything else is at probability 1e-4."""
    def logit(p):
        return float(torch.logit(torch.tensor(p, dtype=torch.float64)))

    cls = torch.full((1, 2, NUM_CLASSES), logit(1e-4))
    cls[0, 0, 1] = logit(cls_prob)
    ctr = torch.full((1, 2, 1), logit(1e-4))
    ctr[0, 0, 0] = logit(ctr_prob)
    reg = torch.full((1, 2, 4), 0.5)  # distances to the four sides: half the anchor size each
    anchors = [[torch.tensor([[0.0, 0.0, 4.0, 4.0], [4.0, 0.0, 8.0, 4.0]])]]
    return {"cls_logits": [cls], "bbox_regression": [reg], "bbox_ctrness": [ctr]}, anchors


@pytest.mark.parametrize("weight, expected", [(0.5, (0.9 * 0.36) ** 0.5), (0.0, 0.9),
                                              (0.25, 0.9 ** 0.75 * 0.36 ** 0.25)])
def test_the_model_scores_with_its_centerness_weight(weight, expected):
    from maritime_sod.models import SmallObjectFCOS

    model = build_detector("fcos_tiny", centerness_weight=weight).eval()
    assert isinstance(model, SmallObjectFCOS) and isinstance(model, FCOS) and model.centerness_weight == weight
    outputs, anchors = _one_location_outputs(0.9, 0.36)
    det = model.postprocess_detections(outputs, anchors, [(8, 8)])[0]
    assert det["labels"].tolist() == [1]  # the other locations' scores stay under score_thresh 0.05
    assert float(det["scores"][0]) == pytest.approx(expected, rel=1e-5)
    # the box is the location's anchor (zero regression, normalised by the anchor size)
    assert det["boxes"][0].tolist() == pytest.approx([0.0, 0.0, 4.0, 4.0], abs=1e-5)
    # a plain attribute: set it on the built model
    model.centerness_weight = 0.0
    assert float(model.postprocess_detections(outputs, anchors, [(8, 8)])[0]["scores"][0]) == pytest.approx(0.9)


def test_centerness_weight_1_ignores_the_class():
    model = build_detector("fcos_tiny", centerness_weight=1.0).eval()
    outputs, anchors = _one_location_outputs(0.9, 0.36)
    det = model.postprocess_detections(outputs, anchors, [(8, 8)])[0]
    # every class of location 0 scores its centerness 0.36 (location 1: 1e-4, under score_thresh)
    assert sorted(det["labels"].tolist()) == list(range(NUM_CLASSES))
    assert det["scores"].tolist() == pytest.approx([0.36] * NUM_CLASSES, rel=1e-5)


def test_centerness_weight_checks():
    for bad in (-0.1, 1.5, float("nan"), "0.3", True):
        with pytest.raises(ValueError, match=r"centerness_weight: expected a number in \[0, 1\], got"):
            build_detector("fcos_tiny", centerness_weight=bad)
    model = build_detector("fcos_tiny").eval()
    assert model.centerness_weight == 0.5  # torchvision's score by default
    with pytest.raises(ValueError, match=r"centerness_weight: expected a number in \[0, 1\], got 2.0"):
        model.centerness_weight = 2.0  # checked when set, so a bad value never reaches a forward pass
    assert model.centerness_weight == 0.5
    with pytest.raises(ValueError, match=r"centerness_weight: expected a number in \[0, 1\], got 1.5"):
        get_detector_config("fcos_tiny", centerness_weight=1.5)


def test_postprocessing_gives_torchvisions_boxes_on_thousands_of_candidates():
    # two images, three levels of random head outputs (distinct scores, so no ties), many above score_thresh:
    # the faster NMS must keep exactly torchvision's boxes, scores and labels, in its order
    g = torch.Generator().manual_seed(5)
    model = build_detector("fcos_tiny").eval()
    model.score_thresh, model.detections_per_img = 0.05, 100
    sizes = [(40, 40), (20, 20), (10, 10)]
    outputs = {"cls_logits": [], "bbox_regression": [], "bbox_ctrness": []}
    anchors = [[], []]
    for h, w in sizes:
        n = h * w
        outputs["cls_logits"].append(torch.randn(2, n, NUM_CLASSES, generator=g) - 1.0)
        outputs["bbox_regression"].append(torch.rand(2, n, 4, generator=g) * 3)
        outputs["bbox_ctrness"].append(torch.randn(2, n, 1, generator=g))
        stride = 160 / h
        ys, xs = torch.meshgrid(torch.arange(h) * stride, torch.arange(w) * stride, indexing="ij")
        level = torch.stack([xs, ys, xs + stride, ys + stride], dim=-1).reshape(-1, 4)
        for a in anchors:
            a.append(level)
    ours = model.postprocess_detections(outputs, anchors, [(160, 160), (150, 120)])
    ref = FCOS.postprocess_detections(model, outputs, anchors, [(160, 160), (150, 120)])
    for o, r in zip(ours, ref):
        assert len(o["scores"]) == 100
        for key in ("boxes", "scores", "labels"):
            assert torch.equal(o[key], r[key]), key


def _conv_bn(cin, cout, affine=True, bias=False):
    return torch.nn.Sequential(torch.nn.Conv2d(cin, cout, 3, 1, 1, bias=bias),
                               torch.nn.BatchNorm2d(cout, affine=affine), torch.nn.ReLU())


def test_fold_batchnorm_by_hand_on_a_one_by_one_conv():
    from maritime_sod.models.factory import fold_batchnorm

    seq = torch.nn.Sequential(torch.nn.Conv2d(1, 1, 1, bias=True), torch.nn.BatchNorm2d(1, eps=0.0))
    with torch.no_grad():
        seq[0].weight.fill_(2.0)
        seq[0].bias.fill_(1.0)
        seq[1].running_mean.fill_(3.0)
        seq[1].running_var.fill_(4.0)
        seq[1].weight.fill_(0.5)
        seq[1].bias.fill_(-1.0)
    seq.eval()
    # BN(2x + 1) = 0.5 * (2x + 1 - 3) / 2 - 1 = 0.5x - 1.5
    assert fold_batchnorm(seq) is seq
    assert isinstance(seq[1], torch.nn.Identity)
    assert seq[0].weight.item() == 0.5 and seq[0].bias.item() == -1.5
    assert seq(torch.tensor([[[[4.0]]]])).item() == 0.5


@pytest.mark.parametrize("affine, bias", [(True, False), (False, True)])
def test_fold_batchnorm_keeps_the_outputs_and_the_memory_format(affine, bias):
    from maritime_sod.models.factory import fold_batchnorm

    torch.manual_seed(0)
    net = torch.nn.Sequential(_conv_bn(3, 8, affine, bias), torch.nn.Sequential(_conv_bn(8, 4, affine, bias)))
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-1, 1)
            m.running_var.uniform_(0.5, 2.0)
            if affine:
                torch.nn.init.uniform_(m.weight, 0.5, 1.5)
                torch.nn.init.uniform_(m.bias, -0.5, 0.5)
    net = net.eval().to(memory_format=torch.channels_last)
    x = torch.rand(2, 3, 17, 23).contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        before = net(x)
        fold_batchnorm(net)
        after = net(x)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
    assert all(m.bias is not None for m in net.modules() if isinstance(m, torch.nn.Conv2d))
    assert all(m.weight.is_contiguous(memory_format=torch.channels_last)
               for m in net.modules() if isinstance(m, torch.nn.Conv2d))
    torch.testing.assert_close(after, before, rtol=1e-5, atol=1e-5)


def test_fold_batchnorm_on_a_detector_keeps_its_boxes_and_leaves_groupnorm():
    from maritime_sod.models.factory import fold_batchnorm

    torch.manual_seed(0)
    model = build_detector("fcos_tiny", score_thresh=0.0, widths=(8, 16, 16, 16), depths=(1, 1, 0, 0),
                           strides=(4, 8, 16), fpn_channels=16).eval()
    for m in model.modules():  # statistics other than the defaults
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 2.0)
    groups = sum(isinstance(m, torch.nn.GroupNorm) for m in model.modules())
    x = [torch.rand(3, 64, 96)]
    with torch.inference_mode():
        before = model(x)[0]
        fold_batchnorm(model)
        after = model(x)[0]
    assert model.batchnorm_folded is True
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    assert sum(isinstance(m, torch.nn.GroupNorm) for m in model.modules()) == groups
    torch.testing.assert_close(after["scores"][:20], before["scores"][:20], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(after["boxes"][:20], before["boxes"][:20], rtol=1e-4, atol=1e-3)


def test_fold_batchnorm_errors():
    from maritime_sod.models.factory import fold_batchnorm

    with pytest.raises(ValueError, match="model: expected a torch.nn.Module, got int"):
        fold_batchnorm(3)
    with pytest.raises(ValueError, match=r"model: expected eval mode to fold BatchNorm, got '0.1' in training mode"):
        fold_batchnorm(torch.nn.Sequential(_conv_bn(3, 4)).train())
