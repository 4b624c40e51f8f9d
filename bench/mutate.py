"""Malformed payloads for the fuzz benchmark: mutations of valid boxpush messages, and random bytes.

:func:`valid_message` makes a valid message of any type with random field values inside their
ranges (from the field specs of protocol/messages.py, so a new field is covered without a
change here). :func:`payloads` mutates the encoding of such messages (one of :data:`MUTATIONS`
each: bit flips, truncation, trailing bytes, a field of the wrong type, NaN/inf, values out of
range, broken arrays, huge lists and arrays, wrong schema names and versions, deep nesting,
missing fields, non-map payloads, bad covariances, oversized payloads) or makes random bytes,
and yields only those that ``protocol.codec.decode(payload, cls)`` refuses with a DecodeError:
every payload it yields must be counted as rejected by whoever decodes it as ``cls``. A
mutation that still decodes (a bit flip inside a float, a field with a default removed) is
left out and counted in :class:`Tally` ``still_valid``; an exception other than DecodeError
out of decode is a codec bug, counted in ``escaped`` with an example.

Pure: numpy, msgpack and protocol/ only; the randomness is the ``numpy.random.Generator``
passed in, so a run is repeatable from its seed.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import struct
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field

import msgpack
import numpy as np

from protocol import codec
from protocol import messages as m
from protocol.schema import (Array, Bool, Covariance, Dict, Float, Int, List, Nested,
                             OptionalCovariance, Str, Vector, specs)

OVERSIZE = codec.DEFAULT_MAX_BYTES + 1
HUGE_LIST = 100_001  # one past List.max_len
NAMES = ("r1", "r2", "b1", "box-7", "g_1", "fuzz")


# --- valid messages --------------------------------------------------------------------------


def _float(spec: Float, rng: np.random.Generator) -> float:
    lo = -100.0 if spec.lo is None else spec.lo
    hi = lo + 200.0 if spec.hi is None else spec.hi
    lo, hi = max(lo, -1e6), min(hi, max(lo, -1e6) + 1e6)
    v = float(rng.uniform(lo, hi))
    if spec.lo_open and v <= lo:
        v = math.nextafter(lo, math.inf)
    if spec.hi_open and v >= hi:
        v = math.nextafter(hi, -math.inf)
    return v


def _covariance(rng: np.random.Generator) -> np.ndarray:
    A = rng.normal(0.0, 0.3, (3, 3))
    P = A @ A.T + 1e-4 * np.eye(3)
    return 0.5 * (P + P.T)


def value_for(spec, rng: np.random.Generator):
    """A valid value for one field spec."""
    if isinstance(spec, OptionalCovariance):
        return np.zeros((0, 0))
    if isinstance(spec, Covariance):
        return _covariance(rng)
    if isinstance(spec, Array):
        shape = tuple(int(rng.integers(1, 5)) if s is None else s for s in spec.shape)
        dt = spec.np_dtype
        if dt.kind == "u":
            return rng.integers(0, 256, shape).astype(dt)
        lo = 0.0 if spec.lo is None else spec.lo
        hi = lo + 10.0 if spec.hi is None else spec.hi
        return rng.uniform(lo, hi, shape).astype(dt)
    if isinstance(spec, Float):
        return _float(spec, rng)
    if isinstance(spec, Int):
        lo = -1000 if spec.lo is None else max(spec.lo, -1000)
        hi = 1000 if spec.hi is None else min(spec.hi, max(lo, 0) + 1000)
        return int(rng.integers(lo, hi + 1))
    if isinstance(spec, Bool):
        return bool(rng.integers(2))
    if isinstance(spec, Str):
        if spec.choices:
            return str(rng.choice(spec.choices))
        if spec.name:
            return str(rng.choice(NAMES))
        return "text"
    if isinstance(spec, Vector):
        return tuple(float(x) for x in rng.uniform(-5, 5, spec.n))
    if isinstance(spec, Nested):
        return valid_message(spec.cls, rng)
    if isinstance(spec, List):
        return tuple(value_for(spec.item, rng) for _ in range(int(rng.integers(0, 3))))
    if isinstance(spec, Dict):
        return {str(rng.choice(NAMES)): value_for(spec.value, rng)
                for _ in range(int(rng.integers(0, 3)))}
    raise TypeError(f"no value for {spec!r}")


def _special(cls, rng: np.random.Generator) -> dict:
    """Fields that must agree with each other (the records' ``_check``)."""
    if cls is m.Scan:
        n = int(rng.integers(1, 40))
        inc = float(rng.uniform(1e-3, 2 * math.pi / 400))
        amin = float(rng.uniform(-math.pi, math.pi - inc * (n - 1)))
        rmax = float(rng.uniform(1.0, 80.0))
        return {"angle_min_rad": amin, "angle_max_rad": amin + inc * (n - 1),
                "angle_increment_rad": inc, "range_min_m": 0.0, "range_max_m": rmax,
                "ranges": rng.uniform(0.0, rmax, n).astype(np.float32)}
    if cls is m.CameraFrame:
        h, w = int(rng.integers(1, 9)), int(rng.integers(1, 9))
        return {"width": w, "height": h,
                "image": rng.integers(0, 256, (h, w, 3)).astype(np.uint8)}
    if cls is m.TruthBox:
        return {"faces": ("red", "green", "blue", "yellow")}
    if cls is m.Goal:
        if rng.integers(2):
            return {"box_id": str(rng.choice(NAMES)), "near": (), "cancel": False}
        return {"box_id": "", "near": (float(rng.uniform(-5, 5)), float(rng.uniform(-5, 5))),
                "cancel": False}
    if cls is m.Task:  # a stand-down (a look needs a goal)
        return {"goal_id": "", "team": (), "slot": 0, "look": False}
    return {}


def valid_message(cls, rng: np.random.Generator):
    """A valid ``cls`` (a message or a nested record) with random values."""
    fixed = _special(cls, rng)
    kw = {f.name: fixed[f.name] if f.name in fixed else value_for(s, rng)
          for f, s in specs(cls)}
    return cls(**kw)


# --- mutations -------------------------------------------------------------------------------


def _paths(body, prefix=()) -> Iterator[tuple]:
    """Every (container, key) under ``body``: map entries and list items, depth first."""
    if isinstance(body, dict):
        for k, v in body.items():
            yield prefix + (k,), body, k, v
            if not (isinstance(v, dict) and "dtype" in v):  # an array map is one leaf
                yield from _paths(v, prefix + (k,))
    elif isinstance(body, list):
        for i, v in enumerate(body):
            yield prefix + (i,), body, i, v
            yield from _paths(v, prefix + (i,))


def _pick(rng, items):
    return items[int(rng.integers(len(items)))] if items else None


def _pack(body) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


OTHER_TYPES = (None, True, False, -1, 0, 2**63, 2**64 - 1, -(2**63), 1.5, "x", "", b"\x00",
               [], {}, [1, 2, 3], {"a": 1}, {"dtype": "<f8", "shape": [3], "data": b"x"})


def mut_random_bytes(body, raw, cls, rng):
    n = int(rng.integers(0, 600))
    b = rng.integers(0, 256, n).astype(np.uint8).tobytes()
    if n and rng.integers(2):  # often a map header first, to get past the first check
        b = bytes([0x80 | int(rng.integers(1, 16))]) + b
    return b


def mut_bit_flip(body, raw, cls, rng):
    b = bytearray(raw)
    for _ in range(int(rng.integers(1, 9))):
        i = int(rng.integers(len(b)))
        b[i] ^= 1 << int(rng.integers(8))
    return bytes(b)


def mut_truncate(body, raw, cls, rng):
    return raw[: int(rng.integers(0, len(raw)))]


def mut_trailing(body, raw, cls, rng):
    return raw + rng.integers(0, 256, int(rng.integers(1, 17))).astype(np.uint8).tobytes()


def mut_wrong_type(body, raw, cls, rng):
    path = _pick(rng, list(_paths(body)))
    _, holder, k, v = path
    choices = [x for x in OTHER_TYPES if type(x) is not type(v)]
    holder[k] = copy.deepcopy(_pick(rng, choices))
    return _pack(body)


def mut_non_finite(body, raw, cls, rng):
    bad = float(_pick(rng, [math.nan, math.inf, -math.inf]))
    floats = [p for p in _paths(body) if isinstance(p[3], float)]
    arrays = [p for p in _paths(body) if isinstance(p[3], dict) and "f" in str(p[3].get("dtype"))]
    p = _pick(rng, floats + arrays)
    if p is None:
        body["stamp"] = bad
    elif isinstance(p[3], float):
        p[1][p[2]] = bad
    else:
        a = p[3]
        size = struct.calcsize("<d" if a["dtype"] == "<f8" else "<f")
        n = len(a["data"]) // size
        a["data"] = struct.pack(f"<{n}{'d' if size == 8 else 'f'}", *([bad] * n))
        if n == 0:
            body["stamp"] = bad
    return _pack(body)


def mut_out_of_range(body, raw, cls, rng):
    leaves = [p for p in _paths(body) if isinstance(p[3], (int, float, str))
              and not isinstance(p[3], bool) and p[2] not in ("schema", "version")]
    p = _pick(rng, leaves)
    if p is None:
        body["seq"] = -1
        return _pack(body)
    _, holder, k, v = p
    if isinstance(v, str):
        holder[k] = _pick(rng, ["a/b", "*", "$x", " ", "-lead", "x" * 300, "no#hash"])
    elif isinstance(v, int):
        holder[k] = _pick(rng, [-1, -(2**62), 2**63 - 1, 10**9 + 7])
    else:
        holder[k] = _pick(rng, [-1e308, 1e308, -1.0, 1e9, 4.0, -4.0])
    return _pack(body)


def mut_array(body, raw, cls, rng):
    arrays = [p for p in _paths(body) if isinstance(p[3], dict) and "dtype" in p[3]]
    p = _pick(rng, arrays)
    if p is None:  # no array in this message: give one where a scalar is
        body["stamp"] = {"dtype": "<f8", "shape": [1], "data": b"\x00" * 8}
        return _pack(body)
    a = p[3]
    how = int(rng.integers(8))
    if how == 0:
        a["shape"] = [s + 1 for s in a["shape"]]
    elif how == 1:
        a["shape"] = [2**40] + a["shape"][1:]
    elif how == 2:
        a["shape"] = [-1] * len(a["shape"])
    elif how == 3:
        a["data"] = a["data"][:-1] if a["data"] else b"\x00"
    elif how == 4:
        a["dtype"] = _pick(rng, [">f4", ">f8", "<i8", "|u1", "<f2", "O", "", 7])
    elif how == 5:
        a["data"] = _pick(rng, ["text", 12, None, [1, 2]])
    elif how == 6:
        a["shape"] = a["shape"] + [1, 1]
    else:
        a["shape"] = [0, 2**62, 3][: max(1, len(a["shape"]))] + [2**62]
    return _pack(body)


def mut_huge(body, raw, cls, rng):
    """A list one past its limit, or an array of half a million items where a few are
    expected."""
    lists = [p for p in _paths(body) if isinstance(p[3], list)]
    arrays = [p for p in _paths(body) if isinstance(p[3], dict) and "dtype" in p[3]]
    if arrays and (not lists or rng.integers(2)):
        a = _pick(rng, arrays)[3]
        n = 1 << 19
        a["shape"] = [n] + [1] * (len(a["shape"]) - 1)
        a["data"] = b"\xff" * (n * (8 if a["dtype"] == "<f8" else 4 if a["dtype"] == "<f4"
                                    else 1))
    elif lists:
        p = _pick(rng, lists)
        p[1][p[2]] = [0] * HUGE_LIST
    else:
        body["source"] = "s" * 300_000
    return _pack(body)


def mut_schema(body, raw, cls, rng):
    others = [c.SCHEMA for c in m.MESSAGE_TYPES if c is not cls]
    choice = int(rng.integers(5))
    if choice == 0:
        del body["schema"]
    else:
        body["schema"] = [_pick(rng, others), "boxpush.Nope", cls.SCHEMA.lower(), 42][choice - 1]
    return _pack(body)


def mut_version(body, raw, cls, rng):
    v = _pick(rng, [0, 2, -1, "1", 1.0, True, None, 2**63, [1], "missing"])
    if v == "missing":
        del body["version"]
    else:
        body["version"] = v
    return _pack(body)


def mut_nesting(body, raw, cls, rng):
    """Lists and maps nested in a field (up to msgpack's packing limit of 511), or a payload of
    nothing but nested one-item lists, deeper than any unpacker allows."""
    if rng.integers(4) == 0:
        return b"\x91" * int(rng.integers(500, 100_000)) + b"\x00"
    deep: object = 0
    for _ in range(int(rng.integers(20, 500))):
        deep = [deep] if rng.integers(2) else {"n": deep}
    k = _pick(rng, [k for k in body if k not in ("schema", "version")])
    body[k] = deep
    return _pack(body)


def mut_missing(body, raw, cls, rng):
    required = [f.name for f, _ in specs(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    for name in ([_pick(rng, required)] if required else list(body))[:1]:
        body.pop(name, None)
    return _pack(body)


def mut_not_a_map(body, raw, cls, rng):
    return _pack(_pick(rng, [[body], 7, "boxpush", None, list(body.items()), 1.5, b"raw",
                             {1: 2, "schema": cls.SCHEMA}]))


def mut_covariance(body, raw, cls, rng):
    covs = [p for p in _paths(body) if isinstance(p[3], dict) and p[3].get("shape") == [3, 3]]
    p = _pick(rng, covs)
    if p is None:
        return mut_array(body, raw, cls, rng)
    P = np.eye(3)
    if rng.integers(2):
        P[0, 1] = 5.0  # not symmetric
    else:
        P[2, 2] = -1.0  # not positive semi-definite
    p[3]["data"] = P.astype("<f8").tobytes()
    return _pack(body)


def mut_oversize(body, raw, cls, rng):
    return raw + b"\x00" * (OVERSIZE - len(raw)) if len(raw) < OVERSIZE else raw


# name -> (function, weight). Oversized and huge payloads are a few MB each: rare.
MUTATIONS = {
    "random_bytes": (mut_random_bytes, 10),
    "bit_flip": (mut_bit_flip, 14),
    "truncate": (mut_truncate, 10),
    "trailing": (mut_trailing, 5),
    "wrong_type": (mut_wrong_type, 14),
    "non_finite": (mut_non_finite, 8),
    "out_of_range": (mut_out_of_range, 8),
    "array": (mut_array, 6),
    "huge": (mut_huge, 0.1),
    "schema": (mut_schema, 5),
    "version": (mut_version, 5),
    "nesting": (mut_nesting, 2),
    "missing_field": (mut_missing, 6),
    "not_a_map": (mut_not_a_map, 3),
    "covariance": (mut_covariance, 3),
    "oversize": (mut_oversize, 0.02),
}


@dataclass
class Tally:
    """What :func:`payloads` made: yielded per mutation, left out as still valid, and decode
    failures that were not a DecodeError (codec bugs), with one example payload each."""

    yielded: Counter = field(default_factory=Counter)
    still_valid: Counter = field(default_factory=Counter)
    escaped: Counter = field(default_factory=Counter)
    examples: dict = field(default_factory=dict)
    by_error: Counter = field(default_factory=Counter)


def payloads(cls, n: int, rng: np.random.Generator, tally: Tally | None = None,
             seeds: int = 16) -> Iterator[tuple[str, bytes]]:
    """``n`` payloads that ``codec.decode(p, cls)`` refuses: (mutation name, payload). Every
    mutation comes once first (so a short run has each), then by weight."""
    tally = tally if tally is not None else Tally()
    bases = []
    for _ in range(seeds):
        raw = codec.encode(valid_message(cls, rng))
        bases.append((msgpack.unpackb(raw, raw=False), raw))
    names = list(MUTATIONS)
    w = np.array([MUTATIONS[k][1] for k in names], dtype=float)
    w /= w.sum()
    first = {k: 20 for k in names}  # each mutation first, up to 20 tries to get one invalid
    made, tries = 0, 0
    while made < n:
        tries += 1
        if tries > 50 * n + 1000:
            raise RuntimeError(f"{cls.__name__}: cannot make {n} invalid payloads")
        if first:
            name = next(iter(first))
            first[name] -= 1
            if first[name] <= 0:
                del first[name]
        else:
            name = names[int(rng.choice(len(names), p=w))]
        body, raw = bases[int(rng.integers(len(bases)))]
        try:
            p = MUTATIONS[name][0](copy.deepcopy(body), raw, cls, rng)
        except (RecursionError, ValueError, OverflowError):  # msgpack cannot pack it
            continue
        try:
            codec.decode(p, cls)
        except codec.DecodeError as e:
            first.pop(name, None)
            tally.yielded[name] += 1
            tally.by_error[type(e).__name__] += 1
            made += 1
            yield name, p
            continue
        except Exception as e:  # decode promises DecodeError only: a codec bug
            tally.escaped[name] += 1
            tally.examples.setdefault(f"{name}: {type(e).__name__}: {e}"[:200], p[:2000])
            continue
        tally.still_valid[name] += 1
