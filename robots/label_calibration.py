"""Label colours learnt from camera frames, and the calibration file the robot loads.

A real robot's camera is calibrated by showing it its labels: here, camera frames taken while
labels are in view (``boxpush calibrate`` collects them from a running world's camera keys).
:func:`learn` finds the labels in the frames with no help from the world: every region of
saturated pixels (the floor, walls, boxes and robots are grey) large enough to hold a 5x5
sample is a label candidate; its circular mean hue names it by the nearest nominal hue of the
colour names a person means (:data:`NOMINAL_HUE`: red 0, yellow 30, green 60, cyan 90, blue 120,
magenta 150, in OpenCV hue units, within :data:`NAME_TOLERANCE`); 5x5 samples from inside it
(away from its blurred edge) go to :meth:`robots.blob.ColourModel.from_patches`, which gives
the paper's hue mean and sigma (the filter keeps 1.2 sigma around the mean) and the 5x5
template the tracker matches. A colour the robot expects and no frame showed is an error that
names it.

The file (TOML, written by :func:`dumps`, read by :func:`load`)::

    frames = 40                        # frames the statistics come from
    source = "world/robots/*/camera"   # where they were taken
    [[colours]]
    name = "red"
    hue_mean = 0.6                     # OpenCV hue units (0..180, 2 degrees each)
    hue_sigma = 2.2
    samples = 312                      # 5x5 samples behind the statistics
    template = [[64.0, ...], ...]      # 5x5 hues re-centred to 64

Nothing here imports zenoh or the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from protocol.schema import (Array, FieldError, Float, Int, List, Nested, Record, Str, fld,
                             read_toml, record_from_doc, toml_text)

from .blob import M, BlobConfig, BlobDetector, ColourModel, _circ_diff, _circ_mean

NOMINAL_HUE = {"red": 0.0, "yellow": 30.0, "green": 60.0, "cyan": 90.0, "blue": 120.0,
               "magenta": 150.0}
NAME_TOLERANCE = 12.0  # hue units a label's mean may lie from its name's nominal hue
MIN_AREA_PX = 40  # smaller saturated regions are too small to sample
SAMPLES_PER_REGION = 5
DEFAULT_FILE = Path(__file__).with_name("labels.toml")  # the packaged calibration


class CalibrationError(ValueError):
    """Frames that cannot calibrate a colour, or a calibration file that cannot be used."""


@dataclass(frozen=True, eq=False, kw_only=True)
class ColourEntry(Record):
    name: str = fld(Str(name=True, allow_empty=False), doc="colour name")
    hue_mean: float = fld(Float(lo=0.0, hi=180.0), doc="circular mean hue (OpenCV units)")
    hue_sigma: float = fld(Float(lo=0.0, hi=90.0, lo_open=True), doc="hue sigma")
    samples: int = fld(Int(lo=1), doc="5x5 samples behind the statistics")
    template: np.ndarray = fld(Array("<f8", (M, M), lo=1.0, hi=254.0),
                               doc="5x5 hues re-centred to 64")

    def model(self) -> ColourModel:
        return ColourModel(self.name, self.hue_mean, self.hue_sigma,
                           np.rint(self.template).astype(np.uint8))


@dataclass(frozen=True, eq=False, kw_only=True)
class Calibration(Record):
    frames: int = fld(Int(lo=1), doc="frames the statistics come from")
    source: str = fld(Str(max_len=1024), "", doc="where the frames were taken")
    colours: tuple = fld(List(Nested(ColourEntry), max_len=64), doc="one entry per colour")

    def _check(self) -> None:
        names = [c.name for c in self.colours]
        if not names:
            raise FieldError("colours", "needs at least one [[colours]] entry")
        for i, n in enumerate(names):
            if n in names[:i]:
                raise FieldError(f"colours[{i}].name", f"duplicate colour {n!r}")

    def detector(self, colours=None, config: BlobConfig = BlobConfig()) -> BlobDetector:
        """A tracker for ``colours`` (default all); a colour the file lacks is an error."""
        have = {c.name: c for c in self.colours}
        want = tuple(have) if colours is None else tuple(colours)
        missing = [c for c in want if c not in have]
        if missing:
            raise CalibrationError(f"the calibration has no {', '.join(missing)} (it has "
                                   f"{', '.join(have)}): run `boxpush calibrate` with those "
                                   "labels in view")
        return BlobDetector(tuple(have[c].model() for c in want), config)


def _name_of(hue: float) -> str | None:
    best = min(NOMINAL_HUE, key=lambda n: abs(float(_circ_diff(hue, NOMINAL_HUE[n]))))
    return best if abs(float(_circ_diff(hue, NOMINAL_HUE[best]))) <= NAME_TOLERANCE else None


def label_samples(image_bgr, config: BlobConfig = BlobConfig()) -> dict[str, list[np.ndarray]]:
    """5x5 BGR samples from inside each saturated region of one frame, by colour name."""
    img = np.asarray(image_bgr, np.uint8)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    mask = ((hsv[..., 1] >= config.min_saturation) & (hsv[..., 2] >= config.min_value))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), 8)
    kernel = np.ones((M, M), np.uint8)
    out: dict[str, list[np.ndarray]] = {}
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] < MIN_AREA_PX:
            continue
        region = (labels == k).astype(np.uint8)
        name = _name_of(_circ_mean(hsv[..., 0][region == 1]))
        if name is None:
            continue
        inner = cv2.erode(region, kernel)  # centres whose whole 5x5 window is in the region
        ys, xs = np.nonzero(inner)
        if len(xs) == 0:
            continue
        picks = np.linspace(0, len(xs) - 1, min(SAMPLES_PER_REGION, len(xs))).round().astype(int)
        out.setdefault(name, []).extend(
            img[ys[i] - 2:ys[i] + 3, xs[i] - 2:xs[i] + 3].copy() for i in picks)
    return out


def learn(frames, colours=None, source: str = "",
          config: BlobConfig = BlobConfig()) -> Calibration:
    """The statistics of every label colour seen in ``frames`` (BGR images); ``colours``, if
    given, must all be among them (else :class:`CalibrationError` names the missing ones)."""
    samples: dict[str, list[np.ndarray]] = {}
    count = 0
    for img in frames:
        count += 1
        for name, patches in label_samples(img, config).items():
            samples.setdefault(name, []).extend(patches)
    missing = [c for c in (colours or ()) if c not in samples]
    if count == 0 or missing or not samples:
        raise CalibrationError(
            f"no {', '.join(missing) or 'label'} seen in {count} frames: put those labels in "
            "front of the camera (nearer than about 5 m) and calibrate again")
    entries = []
    for name in sorted(samples, key=lambda n: NOMINAL_HUE[n]):
        mdl = ColourModel.from_patches(name, samples[name], config.min_sigma_hue)
        entries.append(ColourEntry(name=name, hue_mean=mdl.hue_mean, hue_sigma=mdl.hue_sigma,
                                   samples=len(samples[name]),
                                   template=mdl.template.astype(float)))
    return Calibration(frames=count, source=source, colours=tuple(entries))


def dumps(cal: Calibration, header: str = "") -> str:
    return toml_text(cal, header)


def load(path: str | Path = DEFAULT_FILE) -> Calibration:
    """Read and validate a calibration file; errors name the file and the field."""
    try:
        return record_from_doc(Calibration, read_toml(path))
    except FieldError as e:
        raise CalibrationError(f"{path}: {e}") from None
