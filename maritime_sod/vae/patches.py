"""Input scaling and non-overlapping patching for the VAE (thesis Table 3.3 and Figure 3.18).

The VAE has dense layers, so its input size is fixed (64x64). Images of any size are resized so that their shorter
side falls on a bin of Table 3.3 and then cut into non-overlapping 64x64 patches that are fed as one batch; the
outputs are put back together (*unpatchified*) and mapped to the original image size.

``scaling="thesis"`` (Table 3.3, made precise here):

=====================  =========================  =====================================
shorter side s (px)    shorter side scaled to      patches (square image)
=====================  =========================  =====================================
s < 128                64 (upscaled if s < 64)     1   (documented extension)
128 <= s < 256         128                         4   (2 x 2)
256 <= s < 512         256                         16  (4 x 4)
s >= 512               512                         64  (8 x 8)
=====================  =========================  =====================================

The longer side L becomes ``max(P, P * round(L * t / (s * P)))`` with ``t`` the scaled shorter side and ``P`` the
patch size: the nearest multiple of the patch size that keeps the aspect ratio (e.g. 3840x2160 -> 896x512, 14 x 8
patches; 1920x1080 -> 896x512; 1230x930 -> 704x512, 11 x 8). The thesis's table overlaps at 256 and 512; a
boundary value goes to the larger bin. Resizing is :func:`maritime_sod.tiling.scaling.resize_image` (bilinear,
antialiased when shrinking).

``scaling=None`` keeps the native resolution and pads the bottom/right edges (replicating the border) to a multiple
of the patch size; :meth:`PatchLayout.to_original` then crops instead of resizing. ``scaling=<int>`` sets the
scaled shorter side directly (a multiple of the patch size).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple, Union

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["PatchLayout", "thesis_scaled_size", "patchify", "unpatchify"]

Scaling = Union[str, int, None]


def _bin_short_side(short: int, patch_size: int) -> int:
    if short < 128:
        return patch_size
    if short < 256:
        return 128
    if short < 512:
        return 256
    return 512


def thesis_scaled_size(height: int, width: int, patch_size: int = 64, scaling: Scaling = "thesis") -> Tuple[int, int]:
    """Size ``(new_h, new_w)`` an image of ``height x width`` is resized to before patching (see the module doc).

    ``scaling="thesis"``: Table 3.3 bins; an int: that shorter side; ``None``: the native size padded up to a
    multiple of ``patch_size``.
    """
    if height <= 0 or width <= 0:
        raise ValueError(f"height, width: expected positive ints, got {height}, {width}")
    if not isinstance(patch_size, int) or patch_size <= 0:
        raise ValueError(f"patch_size: expected a positive int, got {patch_size!r}")
    if scaling is None:
        return -(-height // patch_size) * patch_size, -(-width // patch_size) * patch_size
    if scaling == "thesis":
        target = _bin_short_side(min(height, width), patch_size)
    elif isinstance(scaling, int) and not isinstance(scaling, bool):
        if scaling <= 0 or scaling % patch_size:
            raise ValueError(f"scaling: expected a positive multiple of patch_size={patch_size}, got {scaling}")
        target = scaling
    else:
        raise ValueError(f"scaling: expected 'thesis', None or an int, got {scaling!r}")
    short, long_ = (height, width) if height <= width else (width, height)
    long_new = max(patch_size, patch_size * int(round(long_ * target / (short * patch_size))))
    long_new = max(long_new, target)
    return (target, long_new) if height <= width else (long_new, target)


@dataclass(frozen=True)
class PatchLayout:
    """How a batch was resized and cut into patches; returned by :func:`patchify`.

    Attributes:
        batch: number of images B.
        channels: channels C.
        original_size: ``(H, W)`` of the input images.
        size: ``(H', W')`` after resizing (or padding) -- a multiple of ``patch_size``.
        patch_size: side P of the square patches.
        padded: True for ``scaling=None`` (the image was padded, not resized).
    """

    batch: int
    channels: int
    original_size: Tuple[int, int]
    size: Tuple[int, int]
    patch_size: int
    padded: bool = False

    @property
    def grid(self) -> Tuple[int, int]:
        """``(rows, cols)`` of patches per image."""
        return self.size[0] // self.patch_size, self.size[1] // self.patch_size

    @property
    def patches_per_image(self) -> int:
        r, c = self.grid
        return r * c

    @property
    def num_patches(self) -> int:
        return self.batch * self.patches_per_image

    @property
    def scale(self) -> Tuple[float, float]:
        """``(sy, sx)`` = resized / original (1.0 when padded)."""
        if self.padded:
            return 1.0, 1.0
        return self.size[0] / self.original_size[0], self.size[1] / self.original_size[1]

    def windows(self, device: Optional[torch.device] = None) -> Tensor:
        """Patch windows ``LongTensor[n, 4]`` (x1, y1, x2, y2 in resized pixels), row-major, for one image."""
        r, c = self.grid
        p = self.patch_size
        ys, xs = torch.meshgrid(torch.arange(r, device=device), torch.arange(c, device=device), indexing="ij")
        x1, y1 = xs.reshape(-1) * p, ys.reshape(-1) * p
        return torch.stack([x1, y1, x1 + p, y1 + p], dim=1)

    def to_original(self, heatmap: Tensor, mode: str = "bilinear") -> Tensor:
        """Map ``heatmap (Tensor[B, K, H', W'])`` (or ``[H', W']``/``[K, H', W']``) back to the original size.

        Bilinear resize (``align_corners=False``) for resized layouts; a crop of the padding for ``padded`` ones.
        Returns the same rank as given with the last two dims ``(H, W)``.
        """
        if heatmap.ndim < 2 or heatmap.ndim > 4 or tuple(heatmap.shape[-2:]) != tuple(self.size):
            raise ValueError(f"heatmap: expected a Tensor[..., {self.size[0]}, {self.size[1]}], got shape {tuple(heatmap.shape)}")
        ndim = heatmap.ndim
        h4 = heatmap.reshape((-1, 1) + tuple(heatmap.shape[-2:])) if ndim < 4 else heatmap
        H, W = self.original_size
        if self.padded:
            out = h4[..., :H, :W]
        elif h4.shape[0] == 0:
            out = h4.new_zeros(h4.shape[:2] + (H, W))
        else:
            kwargs = {"align_corners": False} if mode in ("bilinear", "bicubic") else {}
            out = F.interpolate(h4.float(), size=(H, W), mode=mode, **kwargs).to(heatmap.dtype)
        return out.reshape(tuple(heatmap.shape[:-2]) + (H, W)) if ndim < 4 else out


def patchify(images: Tensor, patch_size: int = 64, scaling: Scaling = "thesis") -> Tuple[Tensor, PatchLayout]:
    """Resize a batch per Table 3.3 and cut it into non-overlapping square patches.

    Args:
        images (Tensor[B, C, H, W] or Tensor[C, H, W]): float images (any device), or uint8 images, C in (1, 3);
            B may be 0. uint8 images are resized on their uint8 pixels (torch's uint8 kernel on a CPU, through
            float elsewhere: `maritime_sod.tiling.scaling.resize_image`), within one level of the rounded float
            resize, and the patches come back float32 in [0, 1] (``x / 255``), so a large frame is never
            converted to float at its full size.
        patch_size: patch side P (the VAE's input size).
        scaling: "thesis" (Table 3.3), an int (scaled shorter side) or None (pad to a multiple of P).

    Returns:
        ``(patches, layout)``: ``patches (Tensor[B * rows * cols, C, P, P])`` ordered image-major then row-major
        (image b's patch (i, j) is at ``b * rows * cols + i * cols + j``), in the images' float dtype (float32
        for uint8 images), and the :class:`PatchLayout`.
    """
    if not isinstance(images, Tensor) or images.ndim not in (3, 4):
        shape = tuple(images.shape) if isinstance(images, Tensor) else type(images).__name__
        raise ValueError(f"images: expected a Tensor[B, C, H, W] or Tensor[C, H, W], got {shape}")
    x = images.unsqueeze(0) if images.ndim == 3 else images
    b, c, h, w = x.shape
    if c not in (1, 3):  # e.g. an HWC image given as CHW: 128 "channels" of 3 "columns"
        hint = " (an [H, W, C] image? use .permute(2, 0, 1))" if x.shape[-1] in (1, 3, 4) else ""
        raise ValueError(f"images: expected 1 or 3 channels, Tensor[B, C, H, W] or Tensor[C, H, W], got shape "
                         f"{tuple(images.shape)}{hint}")
    nh, nw = thesis_scaled_size(h, w, patch_size, scaling)
    padded = scaling is None
    layout = PatchLayout(b, c, (h, w), (nh, nw), patch_size, padded)
    out_dtype = torch.float32 if x.dtype == torch.uint8 else x.dtype
    if b == 0:
        return x.new_zeros((0, c, patch_size, patch_size), dtype=out_dtype), layout
    if padded:
        x = x.float().div_(255.0) if x.dtype == torch.uint8 else x  # replicate padding needs float
        if (nh, nw) != (h, w):
            x = F.pad(x, (0, nw - w, 0, nh - h), mode="replicate")
    elif (nh, nw) != (h, w):
        from maritime_sod.tiling.scaling import resize_image

        x = resize_image(x if x.dtype == torch.uint8 else x.float(), (nh, nw))[0]
    if x.dtype == torch.uint8:
        x = x.to(torch.float32).div_(255.0)  # maritime_sod.data.image.to_float_image's conversion, after the resize
    x = x.to(out_dtype)
    rows, cols = layout.grid
    p = patch_size
    patches = x.reshape(b, c, rows, p, cols, p).permute(0, 2, 4, 1, 3, 5).reshape(b * rows * cols, c, p, p)
    return patches, layout


def unpatchify(patches: Tensor, layout: PatchLayout) -> Tensor:
    """Inverse of :func:`patchify`: ``patches (Tensor[B * rows * cols, K, P, P])`` -> ``Tensor[B, K, H', W']``.

    ``K`` may differ from the image channels (e.g. 1 for a per-pixel score map).
    """
    rows, cols = layout.grid
    p = layout.patch_size
    if patches.ndim != 4 or patches.shape[0] != layout.num_patches or tuple(patches.shape[2:]) != (p, p):
        raise ValueError(
            f"patches: expected a Tensor[{layout.num_patches}, K, {p}, {p}] for this layout, got shape {tuple(patches.shape)}"
        )
    b, k = layout.batch, patches.shape[1]
    return patches.reshape(b, rows, cols, k, p, p).permute(0, 3, 1, 4, 2, 5).reshape(b, k, rows * p, cols * p)
