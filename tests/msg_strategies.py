"""Hypothesis strategies for every boxpush message, derived from the field specs."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from protocol import messages as m
from protocol.schema import (
    Array,
    Bool,
    Covariance,
    Dict,
    Float,
    Int,
    List,
    Nested,
    OptionalCovariance,
    Str,
    specs,
)

NAMES = st.from_regex(r"\A[A-Za-z0-9_][A-Za-z0-9_-]{0,15}\Z")


def floats(lo, hi, big=1e6, lo_open=False, hi_open=False):
    lo = -big if lo is None else lo
    hi = big if hi is None else min(hi, max(big, lo + 1))
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, exclude_min=lo_open,
                     exclude_max=hi_open)


@st.composite
def covariances(draw):
    A = draw(hnp.arrays(np.float64, (3, 3), elements=st.floats(-3, 3)))
    P = A @ A.T
    return 0.5 * (P + P.T)


EMPTY_COVARIANCE = np.zeros((0, 0))


def for_spec(spec, overrides=None):
    if isinstance(spec, OptionalCovariance):
        return st.one_of(st.just(EMPTY_COVARIANCE), covariances())
    if isinstance(spec, Covariance):
        return covariances()
    if isinstance(spec, Array):
        shape = tuple(3 if s is None else s for s in spec.shape)
        dt = np.dtype(spec.dtype)
        if dt.kind == "u":
            el = st.integers(0, 255)
        else:
            el = st.floats(spec.lo or -1e3, spec.hi or 1e3, width=32 if dt.itemsize == 4 else 64)
        return hnp.arrays(dt, shape, elements=el)
    if isinstance(spec, Float):
        return floats(spec.lo, spec.hi, lo_open=spec.lo_open, hi_open=spec.hi_open)
    if isinstance(spec, Int):
        lo = -(2**40) if spec.lo is None else spec.lo
        hi = 2**40 if spec.hi is None else spec.hi
        return st.integers(lo, hi)
    if isinstance(spec, Bool):
        return st.booleans()
    if isinstance(spec, Str):
        if spec.choices:
            return st.sampled_from(spec.choices)
        if spec.name:
            return NAMES
        return st.text(min_size=0 if spec.allow_empty else 1, max_size=20)
    if isinstance(spec, Nested):
        return record(spec.cls)
    if isinstance(spec, List):
        return st.lists(for_spec(spec.item), max_size=3).map(tuple)
    if isinstance(spec, Dict):
        return st.dictionaries(NAMES, for_spec(spec.value), max_size=3)
    raise TypeError(spec)


@st.composite
def scans(draw):
    n = draw(st.integers(1, 400))
    inc = draw(st.floats(1e-3, 2 * math.pi / 400))
    amin = draw(st.floats(-math.pi, math.pi - inc * (n - 1)))
    rmax = float(np.float32(draw(st.floats(1.0, 80.0))))
    ranges = draw(hnp.arrays(np.float32, n, elements=st.floats(0, rmax, width=32)))
    base = draw(_fields(m.Scan, exclude={"angle_min_rad", "angle_max_rad", "angle_increment_rad",
                                         "range_min_m", "range_max_m", "ranges"}))
    return m.Scan(**base, angle_min_rad=amin, angle_max_rad=amin + inc * (n - 1),
                  angle_increment_rad=inc, range_min_m=0.0, range_max_m=rmax, ranges=ranges)


@st.composite
def frames(draw):
    h, w = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    img = draw(hnp.arrays(np.uint8, (h, w, 3)))
    base = draw(_fields(m.CameraFrame, exclude={"width", "height", "image"}))
    return m.CameraFrame(**base, width=w, height=h, image=img)


@st.composite
def truth_boxes(draw):
    base = draw(_fields(m.TruthBox, exclude={"faces"}))
    return m.TruthBox(**base, faces=tuple(draw(st.lists(NAMES, min_size=4, max_size=4))))


@st.composite
def box_observations(draw):
    """A shared part, when given, is added to the pose covariance: never more than the total."""
    base = draw(_fields(m.BoxObservation, exclude={"shared_covariance"}))
    S = draw(for_spec(OptionalCovariance()))
    if S.size:
        pose = base["pose"]
        base["pose"] = pose.replace(covariance=pose.covariance + S)
    return m.BoxObservation(**base, shared_covariance=S)


@st.composite
def goals(draw):
    """A goal names its box by map id or by a point, never both (a cancel may name neither)."""
    base = draw(_fields(m.Goal, exclude={"box_id", "near", "cancel"}))
    how = draw(st.sampled_from(["id", "near", "cancel"]))
    if how == "id":
        return m.Goal(**base, box_id=draw(NAMES))
    if how == "near":
        return m.Goal(**base, near=(draw(floats(-100, 100)), draw(floats(-100, 100))))
    return m.Goal(**base, cancel=True)


@st.composite
def tasks(draw):
    """A task's robot is in its team at its slot (or the task is empty); a look is a goal's,
    with no box and a team of its robot alone."""
    base = draw(_fields(m.Task, exclude={"team", "slot", "look"}))
    if not base["goal_id"]:
        return m.Task(**base)
    if draw(st.booleans()):
        return m.Task(**{**base, "box_id": ""}, team=(base["robot_id"],), slot=0, look=True)
    team = list(dict.fromkeys(draw(st.lists(NAMES, max_size=3))) )
    team = [r for r in team if r != base["robot_id"]]
    slot = draw(st.integers(0, len(team)))
    team.insert(slot, base["robot_id"])
    return m.Task(**base, team=tuple(team), slot=slot)


SPECIAL = {m.Goal: goals, m.Task: tasks, m.Scan: scans, m.CameraFrame: frames, m.TruthBox: truth_boxes,
           m.BoxObservation: box_observations}


def _fields(cls, exclude=()):
    return st.fixed_dictionaries(
        {f.name: for_spec(s) for f, s in specs(cls) if f.name not in exclude}
    )


def record(cls):
    if cls in SPECIAL:
        return SPECIAL[cls]()
    return _fields(cls).map(lambda kw: cls(**kw))


def any_message():
    return st.one_of([record(c) for c in m.MESSAGE_TYPES])
