"""Procedural sea surface: water hue, multi-scale directional waves, sun glitter, whitecaps, wind streaks, haze.

All fields are float32 and built at a *compose* resolution (at most ~1920 px wide; the caller upsamples the result
to the native image size). Waves are synthesised on a grid in **metres on the sea surface** (a spectral sum of
wave systems, Phillips-like ``k^-4`` elevation spectrum above a peak wavelength, cos^n directional spreading) and
sampled into the image through :class:`~maritime_sod.data.synthetic.geometry.ViewGeometry` with ``cv2.remap``: the
waves have physical sizes, shrink with altitude and, for oblique views, towards the top of the image. The slope
rms is then normalised per sea condition, so a condition looks alike at any altitude.

Shading: water body colour (two hues mixed by a low-frequency patchiness field) x (1 + slope shading), plus sky
reflection with Schlick's Fresnel term (stronger at grazing view), whitecaps (crests of steep waves and an
independent patch field, thresholded to a coverage fraction), wind streaks (lines along the wind), sun glitter
(facets whose slope mirrors the sun into the camera: ``exp(-|S - S_req|² / 2 sigma²)``), an illumination gradient,
vignetting and haze (growing with slant range).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

import cv2
import numpy as np

from ...registry import Registry
from .geometry import ViewGeometry

__all__ = ["SeaCondition", "SEA_CONDITIONS", "get_sea_condition", "SeaParams", "sample_sea_params", "SeaFields",
           "sea_fields", "shade_sea", "compose_shape"]

RGB = Tuple[float, float, float]
Range = Tuple[float, float]

# Water hues (RGB in [0, 1]): (deep, light) pairs; a condition lists the ones it may use.
_HUES: Dict[str, Tuple[RGB, RGB]] = {
    "deep_blue": ((0.015, 0.075, 0.20), (0.04, 0.16, 0.33)),
    "ocean_blue": ((0.03, 0.13, 0.28), (0.06, 0.24, 0.40)),
    "turquoise": ((0.03, 0.30, 0.34), (0.12, 0.52, 0.52)),
    "lake_teal": ((0.07, 0.17, 0.18), (0.13, 0.27, 0.25)),
    "green_grey": ((0.17, 0.22, 0.20), (0.29, 0.34, 0.30)),
    "near_black": ((0.008, 0.016, 0.022), (0.03, 0.05, 0.06)),
}


@dataclass(frozen=True)
class SeaCondition:
    """A named family of sea states; :func:`sample_sea_params` draws one concrete look from it.

    Ranges are ``(low, high)`` sampled uniformly.

    Attributes:
        name (str): the name recorded in ``meta["sea_condition"]``.
        hues (tuple of str): water hue names (keys of the internal hue table) to pick from.
        slope_rms (Range): rms wave slope (calm 0.03, choppy 0.15).
        peak_wavelength_m (Range): wavelength of the dominant waves in metres.
        foam_cover (Range): fraction of the surface under whitecaps.
        streaks (Range): strength of wind streaks (0..1).
        glitter (Range): sun glitter strength (0..3).
        sun_in_view (float): probability that the sun's specular point lies in the image.
        haze (Range): haze amount at nadir (0..1).
        exposure (Range): overall brightness factor.
        noise_std (Range): sensor noise std in 8-bit levels.
    """

    name: str
    hues: Tuple[str, ...]
    slope_rms: Range
    peak_wavelength_m: Range
    foam_cover: Range
    streaks: Range
    glitter: Range
    sun_in_view: float
    haze: Range
    exposure: Range
    noise_std: Range


#: Sea conditions by name (recorded per image in ``meta["sea_condition"]``).
SEA_CONDITIONS: Registry = Registry("sea condition", {
    c.name: c
    for c in (
        SeaCondition("calm_blue", ("deep_blue", "ocean_blue"), (0.03, 0.06), (3.0, 12.0), (0.0, 0.002),
                     (0.1, 0.4), (0.1, 0.5), 0.15, (0.0, 0.10), (0.9, 1.15), (1.5, 3.0)),
        SeaCondition("calm_green", ("lake_teal", "green_grey"), (0.03, 0.07), (2.0, 8.0), (0.0, 0.003),
                     (0.1, 0.5), (0.1, 0.6), 0.15, (0.02, 0.15), (0.9, 1.2), (1.5, 3.0)),
        SeaCondition("choppy_blue", ("deep_blue", "ocean_blue"), (0.10, 0.17), (5.0, 25.0), (0.01, 0.035),
                     (0.2, 0.6), (0.1, 0.5), 0.1, (0.0, 0.12), (0.9, 1.15), (1.5, 3.5)),
        SeaCondition("choppy_turquoise", ("turquoise",), (0.08, 0.15), (4.0, 20.0), (0.005, 0.03),
                     (0.2, 0.6), (0.1, 0.5), 0.1, (0.0, 0.12), (0.9, 1.1), (1.5, 3.5)),
        SeaCondition("greygreen_foam", ("green_grey", "lake_teal"), (0.10, 0.18), (4.0, 20.0), (0.03, 0.08),
                     (0.5, 1.0), (0.1, 0.4), 0.1, (0.05, 0.25), (0.9, 1.15), (2.0, 4.0)),
        SeaCondition("glitter", ("ocean_blue", "lake_teal", "turquoise", "green_grey"), (0.05, 0.12), (3.0, 15.0),
                     (0.0, 0.01), (0.1, 0.5), (1.6, 3.0), 1.0, (0.0, 0.12), (0.85, 1.1), (1.5, 3.0)),
        SeaCondition("dark", ("near_black", "deep_blue"), (0.04, 0.10), (3.0, 15.0), (0.0, 0.01),
                     (0.1, 0.4), (0.05, 0.3), 0.1, (0.0, 0.06), (0.55, 0.85), (3.0, 6.0)),
    )
})


def get_sea_condition(name: str) -> SeaCondition:
    """The sea condition called ``name``; ValueError listing the known names otherwise."""
    return SEA_CONDITIONS.get(name)


@dataclass
class SeaParams:
    """One concrete sea look (sampled from a :class:`SeaCondition`)."""

    condition: str
    deep: np.ndarray
    light: np.ndarray
    sky: np.ndarray
    slope_rms: float
    systems: Tuple[Tuple[float, float, float, float], ...]  # (direction rad, spread exponent, weight, peak k)
    wind_dir: float
    foam_cover: float
    streaks: float
    glitter: float
    sun_zenith: float
    sun_azimuth: float
    haze: float
    haze_color: np.ndarray
    exposure: float
    gradient: Tuple[float, float]  # (amplitude, direction rad) of the illumination ramp
    vignette: float
    noise_std: float
    blur_sigma: float
    jpeg_pre_quality: Optional[int]
    extra: Dict[str, float] = field(default_factory=dict)


def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1]))


def sample_sea_params(cond: SeaCondition, geom: ViewGeometry, rng: np.random.Generator) -> SeaParams:
    """Draw one look of ``cond`` for an image of geometry ``geom``."""
    hue = _HUES[cond.hues[int(rng.integers(len(cond.hues)))]]
    jitter = rng.uniform(0.85, 1.15, 3)
    deep = np.asarray(hue[0]) * jitter
    light = np.asarray(hue[1]) * jitter * rng.uniform(0.9, 1.1)
    sky = np.array([0.75, 0.82, 0.90]) * rng.uniform(0.7, 1.1) + rng.uniform(-0.05, 0.05, 3)
    wind = float(rng.uniform(0, 2 * math.pi))
    peak = _u(rng, cond.peak_wavelength_m)
    # wind sea: short-crested (broad spreading); swell / cross chop at other directions and scales
    systems = [(wind, float(rng.uniform(1.0, 3.0)), 1.0, 2 * math.pi / peak)]
    for _ in range(int(rng.integers(1, 3))):
        systems.append((float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(2, 8)), float(rng.uniform(0.2, 0.7)),
                        2 * math.pi / (peak * float(rng.uniform(0.3, 3.0)))))
    if rng.random() < cond.sun_in_view:
        # specular point inside the image (away from the very border)
        px = rng.uniform(0.15, 0.85) * geom.width
        py = rng.uniform(0.15, 0.85) * geom.height
        gx, gy = geom.ground_coords(np.array([px]), np.array([py]))
        dist = math.hypot(float(gx[0]), float(gy[0]))
        zen = min(max(math.atan2(dist, geom.altitude_m), math.radians(3.0)), math.radians(70.0))
        az = math.atan2(float(gy[0]), float(gx[0]))
    else:
        zen = math.radians(rng.uniform(35, 70))
        az = float(rng.uniform(0, 2 * math.pi))
    haze_color = np.array([0.72, 0.76, 0.80]) * rng.uniform(0.85, 1.1)
    return SeaParams(
        condition=cond.name, deep=deep, light=light, sky=np.clip(sky, 0, 1), slope_rms=_u(rng, cond.slope_rms),
        systems=tuple(systems), wind_dir=wind, foam_cover=_u(rng, cond.foam_cover), streaks=_u(rng, cond.streaks),
        glitter=_u(rng, cond.glitter), sun_zenith=zen, sun_azimuth=az, haze=_u(rng, cond.haze),
        haze_color=haze_color, exposure=_u(rng, cond.exposure),
        gradient=(float(rng.uniform(0.0, 0.25)), float(rng.uniform(0, 2 * math.pi))),
        vignette=float(rng.uniform(0.0, 0.25)), noise_std=_u(rng, cond.noise_std),
        blur_sigma=float(rng.choice([0.0, 0.5, 0.8, 1.1], p=[0.3, 0.35, 0.25, 0.1])),
        jpeg_pre_quality=int(rng.integers(40, 75)) if rng.random() < 0.3 else None,
    )


def compose_shape(width: int, height: int, max_width: int = 1920) -> Tuple[int, int, int]:
    """``(factor, compose_w, compose_h)``: the integer downscale at which the sea is composed."""
    factor = max(1, int(math.ceil(width / max_width - 1e-9)))
    return factor, int(math.ceil(width / factor)), int(math.ceil(height / factor))


@dataclass
class SeaFields:
    """Sea fields at compose resolution ``(Hc, Wc)`` (float32)."""

    slope_x: np.ndarray
    slope_y: np.ndarray
    foam: np.ndarray
    streak: np.ndarray
    noise: np.ndarray  # an independent, isotropic unit-variance field (for object wakes / foam texture)
    factor: int


def _spectral_fields(gh: int, gw: int, cell: float, p: SeaParams, rng: np.random.Generator):
    """Height-derived fields on a (gh, gw) ground grid of ``cell`` metres: slopes, crest and patch fields."""
    kx = (2 * np.pi * np.fft.rfftfreq(gw, cell)).astype(np.float32)[None, :]
    ky = (2 * np.pi * np.fft.fftfreq(gh, cell)).astype(np.float32)[:, None]
    k = np.sqrt(kx * kx + ky * ky)
    k[0, 0] = 1e-6
    ang = np.arctan2(ky, kx)
    kmax = np.float32(0.8 * np.pi / cell)
    cutoff = np.exp(-((k / kmax) ** 4))
    amp = np.zeros_like(k)
    for direction, spread, weight, kp in p.systems:
        spec = k ** -2.0 * np.exp(-0.625 * (kp / k) ** 2)
        amp += np.float32(weight) * spec * np.abs(np.cos(ang - direction)) ** spread
    amp *= cutoff
    shape = (gh, gw // 2 + 1)
    z = (rng.standard_normal(shape, dtype=np.float32) + 1j * rng.standard_normal(shape, dtype=np.float32))
    hh = amp * z
    height = np.fft.irfft2(hh, s=(gh, gw)).astype(np.float32)
    sx = np.fft.irfft2(1j * kx * hh, s=(gh, gw)).astype(np.float32)
    sy = np.fft.irfft2(1j * ky * hh, s=(gh, gw)).astype(np.float32)
    rms = float(np.sqrt(np.mean(sx * sx + sy * sy))) + 1e-12
    sx *= np.float32(p.slope_rms / rms)
    sy *= np.float32(p.slope_rms / rms)
    # independent isotropic field at whitecap scales (~1-6 m) and wind streaks (long along the wind)
    kw = np.float32(2 * np.pi / float(rng.uniform(1.5, 6.0)))
    # (elongated along the wind: wave vectors mostly across it)
    iso = np.exp(-((k / kw - 1.0) ** 2)) / np.sqrt(k) * cutoff * (0.25 + np.abs(np.sin(ang - p.wind_dir)) ** 2)
    z2 = (rng.standard_normal(shape, dtype=np.float32) + 1j * rng.standard_normal(shape, dtype=np.float32))
    patch = np.fft.irfft2(iso * z2, s=(gh, gw)).astype(np.float32)
    across = p.wind_dir + np.pi / 2
    ks = np.float32(2 * np.pi / float(rng.uniform(3.0, 15.0)))
    streak_amp = np.exp(-((k / ks - 1.0) ** 2) * 2.0) * np.abs(np.cos(ang - across)) ** 60 * cutoff
    z3 = (rng.standard_normal(shape, dtype=np.float32) + 1j * rng.standard_normal(shape, dtype=np.float32))
    streak = np.fft.irfft2(streak_amp * z3, s=(gh, gw)).astype(np.float32)
    for f in (height, patch, streak):
        f /= np.float32(f.std() + 1e-12)
    return height, sx, sy, patch, streak


def sea_fields(geom: ViewGeometry, p: SeaParams, rng: np.random.Generator, max_width: int = 1920,
               max_grid_px: int = 1_300_000) -> SeaFields:
    """Wave slopes, whitecaps and streak fields of one image at compose resolution."""
    factor, wc, hc = compose_shape(geom.width, geom.height, max_width)
    xs = (np.arange(wc, dtype=np.float64) + 0.5) * factor
    ys = (np.arange(hc, dtype=np.float64) + 0.5) * factor
    # ground extent: rows are lines of constant Y; X spans widest at the top row
    gx_row, gy_row = geom.ground_coords(xs[None, [0, -1]], ys[:, None])
    x_min, x_max = float(gx_row.min()), float(gx_row.max())
    y_min, y_max = float(gy_row.min()), float(gy_row.max())
    sx_c, _ = geom.scale_at_row(np.array([geom.height / 2.0]))
    cell = 2.0 * factor / float(sx_c[0])  # 2 compose px at the centre row
    gw = int(math.ceil((x_max - x_min) / cell)) + 4
    gh = int(math.ceil((y_max - y_min) / cell)) + 4
    if gw * gh > max_grid_px:
        grow = math.sqrt(gw * gh / max_grid_px)
        cell *= grow
        gw = int(math.ceil((x_max - x_min) / cell)) + 4
        gh = int(math.ceil((y_max - y_min) / cell)) + 4
    gw += gw % 2
    height, sx, sy, patch, streak = _spectral_fields(gh, gw, cell, p, rng)
    slope_mag = np.sqrt(sx * sx + sy * sy) / np.float32(p.slope_rms)
    crest = 0.45 * height + 0.35 * slope_mag + 0.7 * patch
    foam = np.zeros_like(crest)
    if p.foam_cover > 0:
        # whitecaps: soft-edged crest patches, broken up by the fine slope texture
        sub = crest[::5, ::5]
        thr = float(np.quantile(sub, 1.0 - p.foam_cover))
        foam = np.clip((crest - thr) * np.float32(1.0 / 0.9), 0.0, 1.0) ** 1.5
        foam *= np.clip(0.15 + 0.6 * slope_mag, 0.0, 1.0)
    stack = np.stack([sx, sy, foam, streak], axis=-1)
    gx, gy = geom.ground_coords(xs[None, :], ys[:, None])
    map_x = ((gx - x_min) / cell + 2.0).astype(np.float32)
    map_y = ((gy - y_min) / cell + 2.0).astype(np.float32)
    out = cv2.remap(stack, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    noise = cv2.remap(patch, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return SeaFields(out[..., 0], out[..., 1], out[..., 2], out[..., 3], noise, factor)


def _coarse(geom: ViewGeometry, factor: int, hc: int, wc: int, n: int = 48):
    """Pixel centres of a coarse image-space grid (for smooth per-pixel quantities), and its size."""
    cw = n
    ch = max(2, int(round(n * hc / wc)))
    xs = np.linspace(0, geom.width, cw)
    ys = np.linspace(0, geom.height, ch)
    return xs, ys, cw, ch


def _lowfreq(rng: np.random.Generator, hc: int, wc: int, cells: int) -> np.ndarray:
    """Smooth random field in [0, 1] with about ``cells`` blobs across the image."""
    ch = max(2, int(round(cells * hc / wc)))
    small = rng.random((ch + 2, cells + 2), dtype=np.float32)
    big = cv2.resize(small, (wc + 2 * wc // cells, hc + 2 * hc // ch), interpolation=cv2.INTER_CUBIC)
    ox, oy = wc // cells, hc // ch
    return np.clip(big[oy:oy + hc, ox:ox + wc], 0.0, 1.0)


def shade_sea(geom: ViewGeometry, f: SeaFields, p: SeaParams, rng: np.random.Generator,
              foam_extra: Optional[np.ndarray] = None, shadow: Optional[np.ndarray] = None
              ) -> Tuple[np.ndarray, Optional[np.ndarray]]:
    """The sea in RGB float32 ``[Hc, Wc, 3]`` (values ~[0, 1]), object wakes and shadows included.

    The colour is a sum of scalar fields times constant colours (one matrix product at the end)::

        water = (deep + (light - deep) * mix) * shade + sky * reflection
        col   = ((water * (1 - foam) + foam_colour * foam) * (1 - shadow) + glitter * sun) * gain
        col   = col * (1 - haze) + haze_colour * haze

    Args:
        foam_extra (ndarray[Hc, Wc], optional): additional foam coverage in [0, 1] (wakes, splashes).
        shadow (ndarray[Hc, Wc], optional): darkening in [0, 1] (object shadows).

    Returns:
        ``(rgb, glitter)`` with ``glitter`` the specular field ``[Hc, Wc]`` in [0, 1] (None without glitter),
        used by the caller to place full-resolution sparkles.
    """
    hc, wc = f.slope_x.shape
    sx, sy = f.slope_x, f.slope_y
    az = p.sun_azimuth
    light = (sx * np.float32(math.cos(az)) + sy * np.float32(math.sin(az))) * np.float32(1.0 / p.slope_rms)
    np.clip(light, -3.0, 3.0, out=light)
    mix = _lowfreq(rng, hc, wc, int(rng.integers(3, 8)))
    shade = 1.0 + np.float32(0.18) * light
    # Fresnel (Schlick) of the view angle and the specular slope, on a coarse grid (smooth quantities)
    xs, ys, cw, ch = _coarse(geom, f.factor, hc, wc)
    view = geom.view_vectors(xs[None, :], ys[:, None])  # [ch, cw, 3]
    cos_i = np.clip(view[..., 2], 0.05, 1.0)
    fres = 0.02 + 0.98 * (1.0 - cos_i) ** 5
    sun = np.array([math.sin(p.sun_zenith) * math.cos(az), math.sin(p.sun_zenith) * math.sin(az),
                    math.cos(p.sun_zenith)])
    half = view + sun
    half /= np.linalg.norm(half, axis=-1, keepdims=True)
    rng_b = geom.slant_range(xs[None, :], ys[:, None]) / geom.altitude_m  # 1 at the nadir centre
    haze_c = np.clip(1.0 - (1.0 - p.haze) * np.exp(-0.25 * (rng_b - 1.0)), 0.0, 0.9)
    small = np.stack([fres, -half[..., 0] / half[..., 2], -half[..., 1] / half[..., 2], haze_c],
                     axis=-1).astype(np.float32)
    big = cv2.resize(small, (wc, hc), interpolation=cv2.INTER_LINEAR)
    fres_b, req_x, req_y, haze = big[..., 0], big[..., 1], big[..., 2], big[..., 3]
    refl = fres_b * (1.0 + 0.6 * np.clip(light, -2, 2)) * (1.0 + np.float32(0.35 * p.streaks) * np.tanh(f.streak))
    refl *= np.float32(1.4)
    # whitecaps, streak foam and object foam
    foam = f.foam * np.float32(min(1.0, 0.6 + 8 * p.foam_cover))
    if p.streaks > 0.3:
        foam = np.maximum(foam, np.float32(0.5 * (p.streaks - 0.3)) * np.clip(f.streak - 2.2, 0, 1))
    if foam_extra is not None:
        foam = np.maximum(foam, foam_extra)
    # sun glitter: facets whose slope mirrors the sun into the camera
    g = None
    if p.glitter > 0:
        sig = np.float32(0.35 * p.slope_rms + 0.01)
        dx = sx - req_x
        dy = sy - req_y
        g = np.exp((dx * dx + dy * dy) * np.float32(-0.5 / (sig * sig)))
    # illumination gradient, vignetting and exposure
    amp, gdir = p.gradient
    yy = np.linspace(-1, 1, hc, dtype=np.float32)[:, None]
    xx = np.linspace(-1, 1, wc, dtype=np.float32)[None, :] * np.float32(wc / hc)
    ramp = (xx * np.float32(math.cos(gdir)) + yy * np.float32(math.sin(gdir))) / np.float32(1 + wc / hc)
    r2 = (xx * xx / np.float32((wc / hc) ** 2) + yy * yy) / 2
    gain = (1.0 + np.float32(amp) * ramp) * (1.0 - np.float32(p.vignette) * r2) * np.float32(p.exposure)
    # scalar weights of the constant colours
    clear = 1.0 - haze
    lit = gain * clear if shadow is None else gain * clear * (1.0 - shadow)
    k = lit * (1.0 - foam)
    weights = [k * shade, k * mix * shade, k * refl, lit * foam, haze]
    colors = [p.deep, p.light - p.deep, p.sky, np.array([0.86, 0.90, 0.92]) * (0.8 + 0.2 * p.exposure),
              p.haze_color]
    if g is not None:
        weights.append(gain * clear * g)
        colors.append(np.array([1.0, 0.97, 0.9]) * p.glitter)
    channels = []
    for c in range(3):
        acc = weights[0] * np.float32(colors[0][c])
        for wgt, colr in zip(weights[1:], colors[1:]):
            acc = cv2.scaleAdd(wgt, float(colr[c]), acc)
        channels.append(acc)
    return cv2.merge(channels), g
