import pytest
import torch

from maritime_sod.vae import PatchLayout, patchify, thesis_scaled_size, unpatchify


@pytest.mark.parametrize("size, scaled, patches", [
    ((200, 200), (128, 128), 4),       # 128-256 -> 128
    ((128, 128), (128, 128), 4),
    ((300, 300), (256, 256), 16),      # 256-512 -> 256
    ((256, 256), (256, 256), 16),      # boundary goes to the larger bin
    ((700, 700), (512, 512), 64),      # >= 512 -> 512
    ((2160, 3840), (512, 896), 112),   # 4K: 8 x 14 patches
    ((1080, 1920), (512, 896), 112),
    ((930, 1230), (512, 704), 88),
    ((3840, 2160), (896, 512), 112),   # portrait
    ((100, 100), (64, 64), 1),         # below the table: one patch row
    ((20, 30), (64, 128), 2),          # smaller than a patch: upscaled, aspect kept (30 * 64 / 20 = 96 -> 128)
    ((20, 20), (64, 64), 1),
])
def test_table_3_3_bins(size, scaled, patches):
    assert thesis_scaled_size(*size) == scaled
    p, layout = patchify(torch.rand(1, 3, *size))
    assert layout.size == scaled and layout.num_patches == patches and p.shape == (patches, 3, 64, 64)


def test_round_trip_exact_is_resized_image():
    g = torch.Generator().manual_seed(1)
    x = torch.rand(2, 3, 300, 420, generator=g)
    p, layout = patchify(x)
    assert layout.size == (256, 384) and layout.grid == (4, 6)
    resized = torch.nn.functional.interpolate(x, size=(256, 384), mode="bilinear", align_corners=False,
                                              antialias=True)
    assert torch.equal(unpatchify(p, layout), resized)
    # patch order: image-major, row-major
    assert torch.equal(p[1 * 24 + 2 * 6 + 3], resized[1, :, 128:192, 192:256])


def test_uint8_images_are_resized_on_their_pixels_then_made_float():
    g = torch.Generator().manual_seed(2)
    u8 = torch.randint(0, 256, (1, 3, 300, 420), generator=g, dtype=torch.uint8)
    cl = u8.contiguous(memory_format=torch.channels_last)  # as load_image's frames are laid out
    p, layout = patchify(cl)
    pf, layout_f = patchify(u8.float() / 255.0)
    assert layout == layout_f and p.dtype == torch.float32 and p.shape == pf.shape == (24, 3, 64, 64)
    # torch's uint8 kernel: whole levels, within one level of the rounded float resize (1.5 of the unrounded one)
    assert torch.allclose(p * 255.0, (p * 255.0).round(), atol=1e-4)
    assert float((p - pf).abs().max()) <= 1.5 / 255.0 + 1e-6
    # no resize (a 512 px frame) or padding only: exactly the float patches
    square = u8[:, :, :256, :256]
    assert torch.equal(patchify(square)[0], patchify(square.float() / 255.0)[0])
    assert torch.equal(patchify(u8, scaling=None)[0], patchify(u8.float() / 255.0, scaling=None)[0])
    assert patchify(u8[:0])[0].dtype == torch.float32


def test_no_scaling_pads_and_crops_back():
    x = torch.rand(1, 3, 70, 130)
    p, layout = patchify(x, scaling=None)
    assert layout.size == (128, 192) and layout.padded and p.shape[0] == 6
    back = layout.to_original(unpatchify(p, layout))
    assert torch.equal(back, x)


def test_heatmap_to_original_size():
    x = torch.rand(2, 3, 2160, 3840)
    p, layout = patchify(x)
    heat = unpatchify(p[:, :1], layout)
    assert heat.shape == (2, 1, 512, 896)
    full = layout.to_original(heat)
    assert full.shape == (2, 1, 2160, 3840)
    const = layout.to_original(torch.full((2, 1, 512, 896), 0.25))
    assert torch.allclose(const, torch.full_like(const, 0.25))
    assert layout.to_original(heat[0, 0]).shape == (2160, 3840)
    with pytest.raises(ValueError, match="heatmap: expected"):
        layout.to_original(torch.zeros(1, 1, 10, 10))


def test_int_scaling_single_image_and_empty_batch():
    p, layout = patchify(torch.rand(3, 600, 800), scaling=128)
    assert layout.size == (128, 192) and p.shape == (6, 3, 64, 64) and layout.batch == 1
    p, layout = patchify(torch.rand(0, 3, 300, 300))
    assert p.shape == (0, 3, 64, 64) and layout.num_patches == 0
    assert unpatchify(p, layout).shape == (0, 3, 256, 256)
    assert layout.to_original(torch.zeros(0, 1, 256, 256)).shape == (0, 1, 300, 300)


def test_windows_and_scale():
    layout = PatchLayout(1, 3, (300, 600), (256, 512), 64)
    w = layout.windows()
    assert w.shape == (32, 4) and w[9].tolist() == [64, 64, 128, 128]
    assert layout.scale == (256 / 300, 512 / 600)


def test_errors():
    with pytest.raises(ValueError, match="images: expected"):
        patchify(torch.rand(64, 64))
    with pytest.raises(ValueError, match="scaling: expected"):
        patchify(torch.rand(3, 64, 64), scaling="bogus")
    with pytest.raises(ValueError, match="scaling: expected a positive multiple"):
        patchify(torch.rand(3, 64, 64), scaling=100)
    p, layout = patchify(torch.rand(1, 3, 128, 128))
    with pytest.raises(ValueError, match=r"patches: expected a Tensor\[4, K, 64, 64\]"):
        unpatchify(p[:3], layout)
