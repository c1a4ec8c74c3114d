"""maritime_sod.tiling.crops: ROI regions and crop extraction (merge_rois / plan_crops: tests/models/test_two_stage.py)."""
import pytest
import torch

from maritime_sod.tiling import crop_and_resize, gather_windows, resize_image, roi_regions


def test_roi_regions_scale_grow_clip_and_merge():
    # original 200 x 400 frame, scaled by 0.5: ROIs (20, 20, 40, 40) -> (10, 10, 20, 20), (60, 20, 80, 40) ->
    # (30, 10, 40, 20), (380, 180, 400, 200) -> (190, 90, 200, 100); grown by 6 px: the first two overlap
    # ((4, 4, 26, 26) and (24, 4, 46, 26)) and merge into (4, 4, 46, 26); the third is clipped to the 100 x 200
    # scaled frame: (184, 84, 200, 100)
    boxes = torch.tensor([[20.0, 20.0, 40.0, 40.0], [60.0, 20.0, 80.0, 40.0], [380.0, 180.0, 400.0, 200.0]])
    regions, scores = roi_regions(boxes, torch.tensor([0.5, 0.9, 0.7]), torch.tensor([0.5, 0.5]), 100, 200, 6.0)
    assert regions.tolist() == [[4.0, 4.0, 46.0, 26.0], [184.0, 84.0, 200.0, 100.0]]
    assert scores.tolist() == pytest.approx([0.9, 0.7])  # a union keeps its best score; by descending score
    same, _ = roi_regions(boxes[:1], torch.ones(1), None, 100, 200, 0.0)  # boxes already in scaled pixels
    assert same.tolist() == [[20.0, 20.0, 40.0, 40.0]]
    with pytest.raises(ValueError, match=r"context_px: expected a finite number >= 0.0, got -1"):
        roi_regions(boxes, torch.ones(3), None, 100, 200, -1)


def test_crop_and_resize_matches_gathering_from_the_resized_frame_on_a_smooth_image():
    # a linear ramp: every resampling of it gives the same ramp, so roi_align crops of the original equal the
    # crops gathered from the bilinearly resized frame (away from the borders)
    yy, xx = torch.meshgrid(torch.arange(120.0), torch.arange(160.0), indexing="ij")
    image = torch.stack([xx / 160, yy / 120, (xx + yy) / 280])
    scale = torch.tensor([0.5, 0.5])
    scaled, _ = resize_image(image, (60, 80))
    windows = torch.tensor([[10, 10, 42, 42], [30, 20, 62, 52]])
    direct = crop_and_resize(image, windows, scale, 32)
    gathered = gather_windows(scaled, windows)
    assert direct.shape == (2, 3, 32, 32)
    torch.testing.assert_close(direct[..., 1:-1, 1:-1], gathered[..., 1:-1, 1:-1], atol=2e-3, rtol=0)
    out = torch.empty(2, 3, 32, 32)
    assert crop_and_resize(image, windows, scale, 32, out=out) is out
