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
saturation. Each column is composed as runs of rows (``_runs``) and expanded with ``np.repeat``.
Optional noise, from the ``rng`` passed in: a brightness factor per frame
(``brightness_sigma``) and zero-mean, near-Gaussian pixel noise per channel
(``pixel_noise_sigma``, grey levels).

Example (one box 3 m ahead, turned so that its red +x face looks at the camera)::

    import math, numpy as np
    from world_sim.scene import Box, Scene
    from world_sim.sensors.camera import CameraSpec, intrinsics, render_camera
    scene = Scene(boxes=(Box(pose=(3.0, 0.0, math.pi)),))
    img = render_camera((0.0, 0.0, 0.0), scene, CameraSpec(), np.random.default_rng(1))
    fx, fy, cx, cy = intrinsics(CameraSpec())   # img.shape == (240, 320, 3)
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from statistics import NormalDist

import cv2
import numpy as np

from protocol.schema import Float, Int, Record, fld

from ..scene import LABEL_COLOURS_BGR, Geometry, Scene
from .raycast import hit_distances, ray_directions

BACKDROP_BGR = (85, 85, 85)
FLOOR_BGR = (120, 126, 130)


MAX_CAMERA_HZ = 30.0
_SIZE = Int(1, 8192)
_NONNEG = Float(0.0)


@dataclass(frozen=True, eq=False, kw_only=True)
class CameraSpec(Record):
    """Image size, field of view, mount height, rendering depth and noise."""

    width: int = fld(_SIZE, 320, "image columns, px")
    height: int = fld(_SIZE, 240, "image rows, px")
    hfov_deg: float = fld(Float(1.0, 170.0), 60.0, "horizontal field of view")
    mount_height_m: float = fld(_NONNEG, 0.35, "height of the optical axis above the floor")
    range_max_m: float = fld(Float(0.0, lo_open=True), 50.0, "render depth")
    layers: int = fld(_SIZE, 3, "nearest surfaces painted per column")
    pixel_noise_sigma: float = fld(_NONNEG, 0.0, "per-pixel, per-channel noise, grey levels")
    brightness_sigma: float = fld(_NONNEG, 0.0, "per-frame brightness factor noise, 1-sigma")
    rate_hz: float = fld(Float(0.0, MAX_CAMERA_HZ, lo_open=True), 10.0, "frames per sim second")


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


def _colours(L: _Layers, names: tuple[str, ...], brightness: float) -> tuple[np.ndarray, ...]:
    """Surface and label colours per column and layer (W, K, 3), backdrop and floor (3,): uint8."""
    lut = np.array([LABEL_COLOURS_BGR[n] for n in names] + [(0, 0, 0)], dtype=float)
    surf = np.repeat((L.grey * L.shade)[..., None], 3, axis=2)
    label = lut[L.label] * L.shade[..., None]

    def u8(a):
        return np.clip(np.asarray(a, dtype=float) * brightness, 0, 255).astype(np.uint8)

    return u8(surf), u8(label), u8(BACKDROP_BGR), u8(FLOOR_BGR)


def _runs(L: _Layers, spec: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
    """Each column as runs from top to bottom: lengths (W, P) and piece kinds (W, P).

    Kinds: 0 backdrop, 1 floor, 2 + 2k surface of layer k, 3 + 2k its label. Surfaces stand on
    the floor, so a nearer layer's foot is always lower in the image than a farther one's: layer
    k shows in rows ``[top_k, min(foot_k, top of every nearer layer))``, above the nearer ones.
    Row ``i`` is in ``[v0, v1)`` iff ``ceil(v0) <= i < ceil(v1)``.
    """
    _, fy, _, cy = intrinsics(spec)
    H, h = spec.height, spec.mount_height_m
    W, K = L.depth.shape
    f = fy / L.depth

    def row(v):
        return np.clip(np.ceil(v), 0, H).astype(np.int64)

    top, foot = row(cy - f * (L.top_z - h)), row(cy + f * h)
    l0, l1 = row(cy - f * (L.label_z1 - h)), row(cy - f * (L.label_z0 - h))
    top = np.where(L.valid, top, H)
    nearer_top = np.minimum.accumulate(np.c_[np.full(W, H), top[:, :-1]], axis=1)
    end = np.minimum(foot, nearer_top)
    horizon = min(H, max(0, math.floor(cy) + 1))
    lengths, kinds = [], []
    prev = np.zeros(W, dtype=np.int64)

    def gap(upto):
        split = np.clip(horizon, prev, upto)
        lengths.extend([split - prev, upto - split])
        kinds.extend([0, 1])

    for k in range(K - 1, -1, -1):
        show = L.valid[:, k] & (end[:, k] > top[:, k])
        s = np.where(show, np.maximum(top[:, k], prev), prev)
        e = np.where(show, np.maximum(end[:, k], s), s)
        gap(s)
        has = L.label[:, k] >= 0
        a = np.where(has, np.clip(l0[:, k], s, e), e)
        b = np.where(has, np.clip(l1[:, k], a, e), e)
        lengths.extend([a - s, b - a, e - b])
        kinds.extend([2 + 2 * k, 3 + 2 * k, 2 + 2 * k])
        prev = e
    gap(np.full(W, H))
    return np.stack(lengths, axis=1), np.array(kinds)


def render_camera(camera_pose_in_map, scene: Scene, spec: CameraSpec,
                  rng: np.random.Generator) -> np.ndarray:
    """Render one frame from ``camera_pose_in_map`` (x, y, theta): (height, width, 3) uint8 BGR."""
    x, y, theta = (float(v) for v in camera_pose_in_map)
    bearings = column_bearings(spec)
    dirs = ray_directions(theta, bearings)
    g = scene.geometry
    L = _nearest_layers(np.array([x, y]), dirs, bearings, g, spec)
    brightness = 1.0
    if spec.brightness_sigma > 0:
        brightness = float(np.clip(1.0 + rng.normal(0.0, spec.brightness_sigma), 0.2, 2.0))
    surf, label, backdrop, floor = _colours(L, g.label_names, brightness)
    lengths, kinds = _runs(L, spec)
    W, K = L.depth.shape
    table = np.empty((W, 2 + 2 * K, 3), dtype=np.uint8)  # colour of each kind, per column
    table[:, 0], table[:, 1] = backdrop, floor
    table[:, 2::2], table[:, 3::2] = surf, label
    pieces = table[:, kinds]
    cols = np.repeat(pieces.reshape(-1, 3), lengths.ravel(), axis=0)  # column after column
    img = cv2.transpose(cols.reshape(W, spec.height, 3))  # (H, W, 3), far faster than numpy's
    if spec.pixel_noise_sigma > 0:
        img = _add_noise(img, spec.pixel_noise_sigma, rng)
    return img


@functools.lru_cache(maxsize=16)
def _noise_luts(sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Quantile tables of N(0, sigma^2) for a uniform byte u: the positive and negative parts of
    ``round(sigma * Phi^-1((u + 0.5) / 256))`` as uint8 lookup tables."""
    q = np.array([round(sigma * NormalDist().inv_cdf((u + 0.5) / 256)) for u in range(256)])
    q = np.clip(q, -255, 255)
    return np.maximum(q, 0).astype(np.uint8), np.maximum(-q, 0).astype(np.uint8)


def _add_noise(img: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean Gaussian noise of std ``sigma`` per pixel and channel, in whole grey levels,
    saturated at 0 and 255: each uniform random byte is mapped through the normal quantile
    function (tails end at 2.9 sigma); a few table look-ups instead of 230 k normal draws."""
    u = np.frombuffer(rng.bytes(img.size), dtype=np.uint8).reshape(img.shape)
    pos, neg = _noise_luts(float(sigma))
    return cv2.subtract(cv2.add(img, cv2.LUT(u, pos)), cv2.LUT(u, neg))
