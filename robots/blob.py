"""Colour-label blob tracking on camera frames (the 2008 pipeline, with its flaws fixed).

Conventions: images are ``H x W x 3`` uint8 **BGR**, rows top to bottom; pixel ``(u, v)`` is
column ``u``, row ``v``. Hue is OpenCV's: 0..179, two degrees per unit, red at 0 = 180 (a
circle). A blob's ``bearing_rad`` is in the camera frame, REP-103: ``atan2(cx - u, fx)``,
positive to the left (counter-clockwise), 0 on the optical axis.

Pipeline (one :class:`ColourModel` per label colour):

1. BGR -> HSV; pixels with too little saturation or value (greys, shadows: hue is meaningless
   there) are set to a "no hue" code instead of 0, so they never pass as red.
2. Statistical filter: colour k keeps a pixel whose circular hue distance to the calibrated mean
   ``h_k`` is at most ``1.2 sigma_k``, re-centred to ``64 + (h - h_k)``; every other pixel gets
   0. The wrap-around of red is handled by the circular distance, and 0 ("filtered out") is 64
   hue units from every kept value, so it cannot be mistaken for red.
3. SSD template search (``cv2.matchTemplate``, ``TM_SQDIFF``) of the 5x5 template ``T_k``
   (re-centred the same way) over the filtered image; the best match is accepted only when its
   mean squared difference is below what at most ``max_missing_px`` filtered-out pixels in the
   window would cost: **no blob is reported when no label is in view**.
4. The blob is the 8-connected region of kept pixels (closed 3x3) around the match; its centroid
   gives ``(u_px, v_px)``, its area the equivalent diameter ``size_px``, and ``fx, cx`` the
   bearing. Up to ``max_per_colour`` blobs per colour are reported (the best matches first).

Calibration (:meth:`ColourModel.from_patches`): the hue mean and sigma of 5x5 BGR samples of a
label, never typed-in numbers. robots/label_calibration.py takes those samples from camera
frames with labels in view (``boxpush calibrate``) and keeps the models in a file.

Usage::

    from robots import label_calibration
    detector = label_calibration.load().detector(("red", "green", "blue", "yellow"))   # once
    for blob in detector.detect(frame.image, fx=frame.fx, cx=frame.cx):
        blob.colour, blob.u_px, blob.bearing_rad, blob.size_px, blob.confidence

Nothing here imports zenoh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

M = 5  # template side (the paper's m)
CENTRE = 64  # kept hues are re-centred here; 0 means filtered out
NO_HUE = 255  # hue code of pixels without a meaningful hue


@dataclass(frozen=True)
class Blob:
    """One label seen in one frame.

    ``colour``: the label colour (which face); ``u_px``, ``v_px``: centroid (column, row);
    ``bearing_rad``: REP-103 bearing in the camera frame (left positive); ``size_px``: equivalent
    diameter of the blob; ``area_px``: its pixel count; ``confidence``: 0..1 (1: a perfect match
    of a full-sized label).
    """

    colour: str
    u_px: float
    v_px: float
    bearing_rad: float
    size_px: float
    confidence: float
    area_px: int = 0


@dataclass(frozen=True)
class BlobConfig:
    """Tuning of :class:`BlobDetector`."""

    sigma_gate: float = 1.2  # the paper's statistical filter half-width, in sigmas
    min_saturation: int = 80  # 0..255: below this a pixel has no hue
    min_value: int = 30  # 0..255: below this a pixel has no hue
    min_sigma_hue: float = 1.5  # floor on a calibrated hue sigma (hue units)
    max_missing_px: int = 4  # filtered-out pixels a 5x5 match may hold and still count
    min_area_px: int = 9  # smaller regions are noise
    max_per_colour: int = 3


def _circ_diff(h, mean: float):
    """Signed circular hue difference ``h - mean`` in ``[-90, 90)`` hue units."""
    return (np.asarray(h, float) - mean + 90.0) % 180.0 - 90.0


def _circ_mean(h) -> float:
    a = np.asarray(h, float) * (math.pi / 90.0)
    return (math.atan2(np.sin(a).mean(), np.cos(a).mean()) * 90.0 / math.pi) % 180.0


@dataclass(frozen=True, eq=False)
class ColourModel:
    """A label colour's hue statistics: mean and sigma (hue units) and the 5x5 hue template."""

    colour: str
    hue_mean: float
    hue_sigma: float
    template: np.ndarray  # (5, 5) uint8, hues of a sample re-centred to CENTRE

    @classmethod
    def from_patches(cls, colour: str, patches_bgr, min_sigma_hue: float = 1.5) -> "ColourModel":
        """Calibrate from 5x5 BGR samples of the label (a list of (5, 5, 3) uint8 arrays)."""
        patches = [np.asarray(p, np.uint8) for p in patches_bgr]
        if not patches or any(p.shape != (M, M, 3) for p in patches):
            raise ValueError(f"calibration of {colour!r}: needs 5x5x3 BGR patches")
        hsv = [cv2.cvtColor(p, cv2.COLOR_BGR2HSV) for p in patches]
        for p in hsv:
            if np.median(p[..., 1]) < 80:
                raise ValueError(f"calibration of {colour!r}: a sample is not a saturated label")
        hues = np.stack([p[..., 0] for p in hsv]).astype(float)  # (n, 5, 5)
        mean = _circ_mean(hues)
        d = _circ_diff(hues, mean)
        sigma = max(float(np.sqrt(np.mean(d * d))), min_sigma_hue)
        template = np.clip(np.rint(CENTRE + d.mean(axis=0)), 1, 254).astype(np.uint8)
        return cls(colour=colour, hue_mean=mean, hue_sigma=sigma, template=template)

    def lut(self, sigma_gate: float) -> np.ndarray:
        """The statistical filter as a 256-entry lookup table over hue codes."""
        table = np.zeros(256, np.uint8)
        d = _circ_diff(np.arange(180), self.hue_mean)
        keep = np.abs(d) <= sigma_gate * self.hue_sigma
        table[:180][keep] = np.clip(np.rint(CENTRE + d[keep]), 1, 254).astype(np.uint8)
        return table


@dataclass(frozen=True, eq=False)
class BlobDetector:
    """A calibrated detector: one :class:`ColourModel` per label colour, built once."""

    models: tuple[ColourModel, ...]
    config: BlobConfig = BlobConfig()

    def __post_init__(self) -> None:
        if not self.models:
            raise ValueError("BlobDetector needs at least one colour model")
        cfg = self.config
        prepared = []
        for mdl in self.models:
            s = max(mdl.hue_sigma, cfg.min_sigma_hue)
            # a window fully on the label costs at most (gate * sigma)^2 per pixel; each
            # filtered-out pixel costs about CENTRE^2
            thr = (cfg.max_missing_px * CENTRE**2 + M * M * (cfg.sigma_gate * s) ** 2) / (M * M)
            prepared.append((mdl, ColourModel(mdl.colour, mdl.hue_mean, s, mdl.template)
                             .lut(cfg.sigma_gate), thr))
        object.__setattr__(self, "_prepared", tuple(prepared))
        object.__setattr__(self, "_kernel", np.ones((3, 3), np.uint8))

    @property
    def colours(self) -> tuple[str, ...]:
        return tuple(m.colour for m in self.models)

    def hue_codes(self, image_bgr) -> np.ndarray:
        """Step 1: the hue plane, NO_HUE where saturation or value is too low. (H, W) uint8."""
        img = np.asarray(image_bgr)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"image: expected an HxWx3 uint8 BGR array, got shape {img.shape} "
                             f"dtype {img.dtype}")
        h, s, v = cv2.split(cv2.cvtColor(img, cv2.COLOR_BGR2HSV))
        cfg = self.config
        _, low_s = cv2.threshold(s, cfg.min_saturation - 1, 255, cv2.THRESH_BINARY_INV)
        _, low_v = cv2.threshold(v, cfg.min_value - 1, 255, cv2.THRESH_BINARY_INV)
        return cv2.bitwise_or(h, cv2.bitwise_or(low_s, low_v))

    def detect(self, image_bgr, fx: float, cx: float) -> list[Blob]:
        """Every label blob in the frame (best first per colour); empty when none is in view."""
        if not (math.isfinite(fx) and fx > 0):
            raise ValueError(f"fx: must be a positive focal length in pixels, got {fx}")
        if not math.isfinite(cx):
            raise ValueError(f"cx: must be finite, got {cx}")
        hue = self.hue_codes(image_bgr)
        if hue.shape[0] < M or hue.shape[1] < M:
            return []
        blobs: list[Blob] = []
        for mdl, lut, thr in self._prepared:
            filtered = cv2.LUT(hue, lut)
            if cv2.countNonZero(filtered) < self.config.min_area_px:
                continue
            blobs.extend(self._search(mdl.colour, filtered, mdl.template, thr, fx, cx))
        return blobs

    def _search(self, colour, filtered, template, thr, fx, cx) -> list[Blob]:
        """Step 3 and 4 for one colour: SSD minima, then the region around each."""
        cfg = self.config
        # Windows without a kept pixel cost 25 * 64^2, far above any threshold: search only the
        # bounding box of the kept pixels (grown by the template), which gives the same answer.
        bx, by, bw, bh = cv2.boundingRect(filtered)
        H, W = filtered.shape
        rx, ry = max(bx - M + 1, 0), max(by - M + 1, 0)
        rx1, ry1 = min(bx + bw + M - 1, W), min(by + bh + M - 1, H)
        if rx1 - rx < M or ry1 - ry < M:
            return []
        ssd = cv2.matchTemplate(filtered[ry:ry1, rx:rx1], template, cv2.TM_SQDIFF)
        mask = None
        out: list[Blob] = []
        for _ in range(4 * cfg.max_per_colour):
            best, _, (sx, sy), _ = cv2.minMaxLoc(ssd)
            x0, y0 = sx + rx, sy + ry  # window top-left in the image
            per_px = best / (M * M)
            if per_px > thr or len(out) >= cfg.max_per_colour:
                break
            if mask is None:
                _, mask = cv2.threshold(filtered, 0, 255, cv2.THRESH_BINARY)
                mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._kernel)
            win = mask[y0:y0 + M, x0:x0 + M]
            ys, xs = np.nonzero(win == 255)
            if len(xs) == 0:  # this window's pixels belong to a blob already taken
                ssd[sy, sx] = np.inf
                continue
            k = int(np.argmin((ys - 2) ** 2 + (xs - 2) ** 2))
            area, _, _, (x, y, w, h) = cv2.floodFill(mask, None, (int(x0 + xs[k]), int(y0 + ys[k])),
                                                     128, 0, 0, 8)
            ssd[max(y - ry - M + 1, 0):max(y - ry + h, 0),
                max(x - rx - M + 1, 0):max(x - rx + w, 0)] = np.inf
            if area < cfg.min_area_px:
                continue
            mom = cv2.moments((mask[y:y + h, x:x + w] == 128).astype(np.uint8), binaryImage=True)
            u, v = x + mom["m10"] / mom["m00"], y + mom["m01"] / mom["m00"]
            out.append(Blob(colour=colour, u_px=float(u), v_px=float(v),
                            bearing_rad=math.atan2(cx - u, fx),
                            size_px=2.0 * math.sqrt(area / math.pi),
                            confidence=float(np.clip(1.0 - per_px / thr, 0.0, 1.0)),
                            area_px=int(area)))
        return out
