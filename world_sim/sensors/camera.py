"""Pinhole camera model, rendered by casting one ray per image column.

Frames and units: the camera pose is given in ``map`` (x, y, theta; m, rad); the optical axis is
the camera frame's x, at ``spec.mount_height_m`` above the floor, level (no pitch or roll). The
image is ``height x width x 3`` uint8 **BGR**, rows top to bottom, columns left to right.
Pixel ``(u, v)`` has its centre at image coordinates ``(u, v)``; the intrinsics
(:func:`intrinsics`) are ``fx = fy = (width / 2) / tan(hfov / 2)``, ``cx = (width - 1) / 2``,
``cy = (height - 1) / 2``. A point at ``(x_c, y_c)`` in the camera frame (x forward, y left) and
height ``z`` appears in column ``u = cx - fx * y_c / x_c`` and row ``v = cy - fy * (z - h) / x_c``;
so the bearing of column ``u`` is ``atan2(cx - u, fx)`` (positive to the left, CCW).

Column ``u``'s ray meets the walls, boxes and robots; the ``spec.layers`` nearest surfaces are
painted far to near (so a tall wall shows above a low robot). Vertical extents, and the extent of
each circular label within a column, are exact in perspective. Above everything is a dark
backdrop; below the horizon, the floor. Box faces are grey, shaded by the angle of incidence;
labels are saturated colours (scene.LABEL_COLOURS_BGR); floor, walls and robots have low
saturation. Optional noise, from the ``rng`` passed in: a brightness factor per frame
(``brightness_sigma``) and Gaussian pixel noise (``pixel_noise_sigma``, grey levels).

Example (one box 3 m ahead, turned so that its red +x face looks at the camera)::

    import math, numpy as np
    from world_sim.scene import Box, Scene
    from world_sim.sensors.camera import CameraSpec, intrinsics, render_camera
    scene = Scene(boxes=(Box(pose=(3.0, 0.0, math.pi)),))
    img = render_camera((0.0, 0.0, 0.0), scene, CameraSpec(), np.random.default_rng(1))
    fx, fy, cx, cy = intrinsics(CameraSpec())   # img.shape == (240, 320, 3)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..scene import LABEL_COLOURS_BGR, Geometry, Scene
from .raycast import hit_distances, ray_directions

BACKDROP_BGR = (85, 85, 85)
FLOOR_BGR = (120, 126, 130)


@dataclass(frozen=True)
class CameraSpec:
    """Image size, field of view, mount height, rendering depth and noise."""

    width: int = 320
    height: int = 240
    hfov_deg: float = 60.0
    mount_height_m: float = 0.35
    range_max_m: float = 50.0
    layers: int = 3
    pixel_noise_sigma: float = 0.0
    brightness_sigma: float = 0.0
    rate_hz: float = 10.0

    def __post_init__(self) -> None:
        for name in ("width", "height", "layers"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 1 <= v <= 8192):
                raise ValueError(f"camera {name}: must be an integer in 1..8192, got {v!r}")
        if not 1.0 <= self.hfov_deg <= 170.0:
            raise ValueError(f"camera hfov_deg: must be in [1, 170], got {self.hfov_deg}")
        if not self.mount_height_m >= 0:
            raise ValueError(f"camera mount_height_m: must be >= 0, got {self.mount_height_m}")
        for name in ("range_max_m", "rate_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"camera {name}: must be > 0, got {getattr(self, name)}")
        for name in ("pixel_noise_sigma", "brightness_sigma"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"camera {name}: must be >= 0, got {getattr(self, name)}")


def intrinsics(spec: CameraSpec) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` in pixels (square pixels, principal point at the image centre)."""
    fx = (spec.width / 2) / math.tan(math.radians(spec.hfov_deg) / 2)
    return fx, fx, (spec.width - 1) / 2, (spec.height - 1) / 2


def column_bearings(spec: CameraSpec) -> np.ndarray:
    """Bearing of every column's ray in the camera frame (width,), rad, CCW (left) positive."""
    fx, _, cx, _ = intrinsics(spec)
    return np.arctan2(cx - np.arange(spec.width), fx)


@dataclass(frozen=True)
class _Layers:
    """The K nearest surfaces of every column: all arrays (W, K)."""

    valid: np.ndarray
    depth: np.ndarray
    top_z: np.ndarray
    grey: np.ndarray
    shade: np.ndarray
    label: np.ndarray  # index into Geometry.label_names, -1: none in this column
    label_z0: np.ndarray
    label_z1: np.ndarray


def _nearest_layers(origin, dirs, bearings, g: Geometry, spec: CameraSpec) -> _Layers:
    t, s = hit_distances(origin, dirs, g)
    W, n = t.shape
    K = max(1, min(spec.layers, n))
    if n == 0:
        z = np.zeros((W, 1))
        return _Layers(z.astype(bool), z + 1, z, z, z, z.astype(int) - 1, z, z)
    j = np.argpartition(t, K - 1, axis=1)[:, :K] if K < n else np.argsort(t, axis=1)
    tk = np.take_along_axis(t, j, axis=1)
    order = np.argsort(tk, axis=1)
    j, tk = np.take_along_axis(j, order, axis=1), np.take_along_axis(tk, order, axis=1)
    valid = np.isfinite(tk) & (tk <= spec.range_max_m)
    S = g.n_segments
    seg = j < S
    js, jc = np.where(seg, j, 0), np.where(seg, 0, j - S)
    tk = np.where(valid, tk, 1.0)
    dx, dy = dirs[:, :1], dirs[:, 1:]
    if S:
        e = g.seg_vec[js]
        cos_seg = np.abs(dx * e[..., 1] - dy * e[..., 0]) / g.seg_len[js]
    else:
        cos_seg = np.zeros_like(tk)
    if len(g.circ_r):
        hx = origin[0] + tk * dx - g.circ_centre[jc, 0]
        hy = origin[1] + tk * dy - g.circ_centre[jc, 1]
        cos_circ = np.abs(dx * hx + dy * hy) / g.circ_r[jc]
    else:
        cos_circ = np.zeros_like(tk)
    cos_inc = np.where(seg, cos_seg, cos_circ)
    if S:
        u = (np.take_along_axis(s, js, axis=1) - 0.5) * g.seg_len[js]
        half2 = g.seg_label_r[js] ** 2 - u * u
        label = np.where(seg & valid & (half2 > 0) & (g.seg_label[js] >= 0), g.seg_label[js], -1)
        half = np.sqrt(np.maximum(half2, 0.0))
        lz = g.seg_label_z[js]
    else:
        label = np.full_like(j, -1)
        half = lz = np.zeros_like(tk)
    top = np.where(seg, g.seg_height[js] if S else 0.0,
                   g.circ_height[jc] if len(g.circ_r) else 0.0)
    grey = np.where(seg, g.seg_grey[js] if S else 0.0, g.circ_grey[jc] if len(g.circ_r) else 0.0)
    return _Layers(valid=valid, depth=tk * np.cos(bearings)[:, None], top_z=top, grey=grey,
                   shade=0.55 + 0.45 * np.clip(cos_inc, 0.0, 1.0), label=label,
                   label_z0=lz - half, label_z1=lz + half)


def _palette(L: _Layers, names: tuple[str, ...], brightness: float) -> np.ndarray:
    """Per-column colours (W, 2 + 2K, 3) uint8: backdrop, floor, then surface and label per layer."""
    W, K = L.depth.shape
    pal = np.empty((W, 2 + 2 * K, 3))
    pal[:, 0] = BACKDROP_BGR
    pal[:, 1] = FLOOR_BGR
    lut = np.array([LABEL_COLOURS_BGR[n] for n in names] + [(0, 0, 0)], dtype=float)
    pal[:, 2::2] = (L.grey * L.shade)[..., None]
    pal[:, 3::2] = lut[L.label] * L.shade[..., None]
    return np.clip(pal * brightness, 0, 255).astype(np.uint8)


def render_camera(camera_pose_in_map, scene: Scene, spec: CameraSpec,
                  rng: np.random.Generator) -> np.ndarray:
    """Render one frame from ``camera_pose_in_map`` (x, y, theta): (height, width, 3) uint8 BGR."""
    x, y, theta = (float(v) for v in camera_pose_in_map)
    _, fy, _, cy = intrinsics(spec)
    h = spec.mount_height_m
    bearings = column_bearings(spec)
    dirs = ray_directions(theta, bearings)
    g = scene.geometry
    L = _nearest_layers(np.array([x, y]), dirs, bearings, g, spec)
    rows = np.arange(spec.height, dtype=float)[:, None]
    idx = np.where(rows > cy, 1, 0).astype(np.uint8)
    f = fy / L.depth  # (W, K): pixels per metre at each layer's depth
    v_top = cy - f * (L.top_z - h)
    v_bot = cy + f * h
    v_l0 = cy - f * (L.label_z1 - h)
    v_l1 = cy - f * (L.label_z0 - h)
    for k in range(L.depth.shape[1] - 1, -1, -1):  # far to near
        surf = L.valid[:, k] & (rows >= v_top[:, k]) & (rows < v_bot[:, k])
        idx = np.where(surf, np.uint8(2 + 2 * k), idx)
        lab = (L.label[:, k] >= 0) & (rows >= v_l0[:, k]) & (rows < v_l1[:, k])
        idx = np.where(lab, np.uint8(3 + 2 * k), idx)
    brightness = 1.0
    if spec.brightness_sigma > 0:
        brightness = float(np.clip(1.0 + rng.normal(0.0, spec.brightness_sigma), 0.2, 2.0))
    pal = _palette(L, g.label_names, brightness)
    img = pal[np.arange(spec.width)[None, :], idx]
    if spec.pixel_noise_sigma > 0:
        noise = rng.standard_normal(img.shape, dtype=np.float32) * np.float32(spec.pixel_noise_sigma)
        img = np.clip(img + noise, 0, 255).astype(np.uint8)
    return img
