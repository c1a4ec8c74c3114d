"""maritime_sod.draw: detections drawn for a person (colours from classes.CLASS_COLORS, BGR output)."""
import numpy as np
import pytest

from maritime_sod.classes import CLASS_COLORS
from maritime_sod.draw import draw_detections, text_scale


def test_box_drawn_in_class_colour_bgr_and_input_untouched():
    img = np.zeros((400, 600, 3), np.uint8)
    out = draw_detections(img, [[300, 200, 340, 240]], [0.9], [2], legend=False)
    assert out.shape == (400, 600, 3) and out.dtype == np.uint8 and img.max() == 0
    # the frame is drawn just outside the box (pad = 2 px at this size): row 240 + 2, column 320
    r, g, b = CLASS_COLORS[2]
    assert out[242, 320].tolist() == [b, g, r]
    assert out[220, 320].tolist() == [0, 0, 0]  # the object itself is not covered


def test_legend_and_empty_detections():
    img = np.full((300, 300, 3), 40, np.uint8)
    out = draw_detections(img, [], [], [], title="no altitude: native size")
    assert out[5:40, 5:60].max() > 40  # legend text drawn in the corner
    assert (out[200:, 200:] == 40).all()


def test_text_scales_with_the_image_and_errors():
    assert text_scale(2160, 3840)[0] > text_scale(640, 640)[0]
    with pytest.raises(ValueError, match="image_rgb: expected an ndarray"):
        draw_detections(np.zeros((10, 10), np.uint8), [], [], [])
    with pytest.raises(ValueError, match="equal lengths"):
        draw_detections(np.zeros((10, 10, 3), np.uint8), [[0, 0, 1, 1]], [], [1])
