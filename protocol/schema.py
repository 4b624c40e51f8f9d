"""Field specifications: how a message field looks on the wire and what values it may take.

Each dataclass field of a :class:`Record` carries a :class:`Spec` in its metadata (made with
:func:`fld`). A spec converts a value to its msgpack form (``to_wire``), back from it with type
checks (``from_wire``), and checks a value's range, shape and finiteness (``check``). Records run
the checks in ``__post_init__``, so a message that exists is a valid message, whether it was
built in code or decoded from the wire. Every violation raises :class:`FieldError` naming the
field's path (``observations[2].pose.covariance``).

Arrays travel as ``{"dtype": "<f4", "shape": [361], "data": <raw little-endian bytes>}``.

The same records describe documents people write (TOML or JSON files: a robot's configuration, a
scenario, the coordinator's saved state): :func:`record_from_doc` reads one, with arrays as
nested lists, and refuses unknown keys (a typo must not fall back to a default), so every file
and every message is validated by one mechanism, each error naming its field's path.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import MISSING, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from . import keys


class FieldError(ValueError):
    """A field value that is not allowed: wrong type, shape, range or a broken invariant."""

    def __init__(self, path: str, problem: str):
        self.path = path
        self.problem = problem
        super().__init__(f"{path}: {problem}" if path else problem)

    def under(self, prefix: str) -> "FieldError":
        return FieldError(f"{prefix}.{self.path}" if self.path else prefix, self.problem)


def _type_name(v: Any) -> str:
    return type(v).__name__


class Spec:
    """Base spec: values pass through unchanged."""

    doc_type = "any"

    def coerce(self, v: Any) -> Any:
        return v

    def check(self, v: Any, path: str) -> None:
        pass

    def to_wire(self, v: Any) -> Any:
        return v

    def from_wire(self, w: Any, path: str) -> Any:
        return w

    def from_doc(self, d: Any, path: str) -> Any:
        """The value from a document (TOML, JSON): as on the wire, unless a spec says otherwise."""
        return self.from_wire(d, path)


@dataclass(frozen=True)
class Float(Spec):
    """A finite float in ``[lo, hi]`` (an end is excluded with ``lo_open`` / ``hi_open``)."""

    lo: float | None = None
    hi: float | None = None
    unit: str = ""
    lo_open: bool = False
    hi_open: bool = False
    doc_type = "float"

    def coerce(self, v):
        if isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool):
            return float(v)
        return v

    def check(self, v, path):
        if not isinstance(v, float):
            raise FieldError(path, f"expected a number, got {_type_name(v)}")
        if not math.isfinite(v):
            raise FieldError(path, f"must be finite, got {v}")
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            raise FieldError(path, f"must be {'>' if self.lo_open else '>='} {self.lo}, got {v}")
        if self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi):
            raise FieldError(path, f"must be {'<' if self.hi_open else '<='} {self.hi}, got {v}")

    def from_wire(self, w, path):
        if isinstance(w, bool) or not isinstance(w, (int, float)):
            raise FieldError(path, f"expected a number, got {_type_name(w)}")
        return float(w)

    def from_doc(self, d, path):
        if isinstance(d, bool) or not isinstance(d, (int, float)):
            raise FieldError(path, f"expected a number, got {d!r}; must be a finite number")
        return float(d)


@dataclass(frozen=True)
class Degrees(Float):
    """An angle a document gives in degrees; the value is in radians (bounds in radians too).

    Used as the spec of a :attr:`Record.DOC_KEYS` alias: ``{"angle_min_deg": ("angle_min_rad",
    Degrees())}``.
    """

    def from_doc(self, d, path):
        return math.radians(super().from_doc(d, path))


@dataclass(frozen=True)
class Vector(Spec):
    """A tuple of ``n`` finite floats (a pose ``[x, y, theta]``, a point ``[x, y]``)."""

    n: int = 3
    unit: str = ""
    doc_type = "vector"

    def coerce(self, v):
        if isinstance(v, (list, tuple, np.ndarray)) and all(
                isinstance(c, (int, float, np.floating, np.integer)) and not isinstance(c, bool)
                for c in v):
            return tuple(float(c) for c in v)
        return v

    def check(self, v, path, written: Any = None):
        what = "[x, y, theta]" if self.n == 3 else "[x, y]" if self.n == 2 else f"{self.n} numbers"
        if (not isinstance(v, tuple) or len(v) != self.n
                or not all(isinstance(c, float) and math.isfinite(c) for c in v)):
            shown = v if written is None else written
            raise FieldError(path, f"must be {self.n} finite numbers {what}, got {shown!r}")

    def from_wire(self, w, path):
        if not isinstance(w, list):
            self.check(w, path)
        return self.coerce(w)

    def from_doc(self, d, path):
        if isinstance(d, list) and len(d) == self.n:
            for i, c in enumerate(d):
                if isinstance(c, bool) or not isinstance(c, (int, float)):
                    raise FieldError(f"{path}[{i}]", f"expected a number, got {c!r}")
        v = self.coerce(d)
        self.check(v, path, written=d)
        return v


_ANGLE_TOL = 1e-9


def Angle(unit: str = "rad") -> Float:
    """A heading in radians, wrapped to (-pi, pi] (a tolerance of 1e-9 rad is allowed)."""
    return Float(-math.pi - _ANGLE_TOL, math.pi + _ANGLE_TOL, unit)


@dataclass(frozen=True)
class Int(Spec):
    lo: int | None = None
    hi: int | None = None
    doc_type = "int"

    def coerce(self, v):
        if isinstance(v, np.integer):
            return int(v)
        return v

    def check(self, v, path):
        if isinstance(v, bool) or not isinstance(v, int):
            raise FieldError(path, f"expected an integer, got {_type_name(v)}")
        if self.lo is not None and v < self.lo:
            raise FieldError(path, f"must be >= {self.lo}, got {v}")
        if self.hi is not None and v > self.hi:
            raise FieldError(path, f"must be <= {self.hi}, got {v}")

    def from_wire(self, w, path):
        if isinstance(w, bool) or not isinstance(w, int):
            raise FieldError(path, f"expected an integer, got {_type_name(w)}")
        return w


@dataclass(frozen=True)
class Bool(Spec):
    doc_type = "bool"

    def check(self, v, path):
        if not isinstance(v, bool):
            raise FieldError(path, f"expected a bool, got {_type_name(v)}")

    def from_wire(self, w, path):
        self.check(w, path)
        return w


@dataclass(frozen=True)
class Str(Spec):
    """A string; ``name=True`` requires a valid key chunk (ids), ``choices`` a closed set."""

    name: bool = False
    choices: tuple[str, ...] | None = None
    max_len: int = 256
    allow_empty: bool = True
    doc_type = "str"

    def check(self, v, path):
        if not isinstance(v, str):
            raise FieldError(path, f"expected a string, got {_type_name(v)}")
        if len(v) > self.max_len:
            raise FieldError(path, f"longer than {self.max_len} characters")
        if self.choices is not None:
            if v not in self.choices:
                raise FieldError(path, f"must be one of {self.choices}, got {v!r}")
        elif self.name and not (self.allow_empty and v == ""):
            try:
                keys.check_name(v)
            except keys.KeyError_ as e:
                raise FieldError(path, str(e)) from None
        elif not self.allow_empty and v == "":
            raise FieldError(path, "must not be empty")

    def from_wire(self, w, path):
        if not isinstance(w, str):
            raise FieldError(path, f"expected a string, got {_type_name(w)}")
        return w


@dataclass(frozen=True)
class Array(Spec):
    """A numpy array of a fixed dtype; ``shape`` entries of ``None`` are free."""

    dtype: str = "<f8"
    shape: tuple[int | None, ...] = (None,)
    finite: bool = True
    lo: float | None = None
    hi: float | None = None
    max_items: int = 1 << 26
    doc_type = "array"

    @property
    def np_dtype(self) -> np.dtype:
        return np.dtype(self.dtype)

    def coerce(self, v):
        if isinstance(v, (np.ndarray, list, tuple)):
            a = np.asarray(v)
            if a.dtype != self.np_dtype and a.dtype.kind in "fiub" and a.size:
                a = a.astype(self.np_dtype)
            elif a.size == 0:
                a = a.astype(self.np_dtype)
            if a.flags.writeable:
                a = a.copy()
                a.setflags(write=False)
            return a
        return v

    def _check_shape(self, shape: tuple[int, ...], path: str) -> None:
        if len(shape) != len(self.shape) or any(
            want is not None and got != want for got, want in zip(shape, self.shape)
        ):
            want = tuple("N" if s is None else s for s in self.shape)
            raise FieldError(path, f"shape {tuple(shape)} does not match {want}")

    def check(self, v, path):
        if not isinstance(v, np.ndarray):
            raise FieldError(path, f"expected an array, got {_type_name(v)}")
        if v.dtype != self.np_dtype:
            raise FieldError(path, f"dtype {v.dtype.str} is not {self.dtype}")
        self._check_shape(v.shape, path)
        if v.dtype.kind == "f" and self.finite and v.size and not np.isfinite(v).all():
            raise FieldError(path, "contains NaN or infinite values")
        if self.lo is not None and v.size and v.min() < self.lo:
            raise FieldError(path, f"values must be >= {self.lo}, min is {v.min()}")
        if self.hi is not None and v.size and v.max() > self.hi:
            raise FieldError(path, f"values must be <= {self.hi}, max is {v.max()}")

    def to_wire(self, v):
        a = np.ascontiguousarray(v, dtype=self.np_dtype.newbyteorder("<"))
        return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}

    def from_wire(self, w, path):
        if not isinstance(w, dict):
            raise FieldError(path, f"expected an array map, got {_type_name(w)}")
        dt, shape, data = w.get("dtype"), w.get("shape"), w.get("data")
        if dt != self.np_dtype.newbyteorder("<").str and not (
            self.np_dtype.itemsize == 1 and dt == self.np_dtype.str
        ):
            raise FieldError(path, f"dtype {dt!r} is not {self.dtype}")
        if not isinstance(shape, list) or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape
        ):
            raise FieldError(path, "shape must be a list of non-negative integers")
        if not isinstance(data, bytes):
            raise FieldError(path, f"data must be bytes, got {_type_name(data)}")
        self._check_shape(tuple(shape), path)
        n = math.prod(shape)
        if n > self.max_items:
            raise FieldError(path, f"{n} items is more than the limit {self.max_items}")
        if len(data) != n * self.np_dtype.itemsize:
            raise FieldError(
                path, f"{len(data)} bytes do not match shape {tuple(shape)} of {self.dtype}"
            )
        a = np.frombuffer(data, dtype=np.dtype(dt)).reshape(shape)
        if a.dtype != self.np_dtype:
            a = a.astype(self.np_dtype)
        return a

    def from_doc(self, d, path):
        """Nested lists of numbers (a matrix as a list of rows)."""
        def numbers(x):
            return (isinstance(x, (int, float)) and not isinstance(x, bool)) or (
                isinstance(x, list) and all(numbers(y) for y in x))
        if not isinstance(d, list) or not numbers(d):
            raise FieldError(path, f"expected a list of numbers, got {d!r}"[:200])
        try:
            a = np.array(d, dtype=self.np_dtype)
        except ValueError:
            raise FieldError(path, "rows of different lengths") from None
        self._check_shape(a.shape, path)
        return a


PSD_TOL = 1e-9


@dataclass(frozen=True)
class Covariance(Array):
    """A 3x3 float64 covariance over (x, y, theta): symmetric and positive semi-definite."""

    dtype: str = "<f8"
    shape: tuple[int | None, ...] = (3, 3)
    doc_type = "covariance"

    def check(self, v, path):
        super().check(v, path)
        scale = max(1.0, float(np.abs(v).max()))
        if float(np.abs(v - v.T).max()) > 1e-9 * scale:  # np.allclose(atol=), 5x cheaper
            raise FieldError(path, "covariance is not symmetric")
        if float(np.linalg.eigvalsh(0.5 * (v + v.T)).min()) < -PSD_TOL * scale:
            raise FieldError(path, "covariance is not positive semi-definite")


@dataclass(frozen=True)
class OptionalCovariance(Covariance):
    """A :class:`Covariance`, or an empty array (shape ``[0, 0]``): "not given".

    Any array without items reads as empty (``[0]`` as well as ``[0, 0]``); values are either
    3x3 or of shape (0, 0). :func:`given` tells which."""

    shape: tuple[int | None, ...] = (None, None)
    doc_type = "covariance or empty"

    @staticmethod
    def given(v: np.ndarray) -> bool:
        return v.size > 0

    def coerce(self, v):
        v = super().coerce(v)
        if isinstance(v, np.ndarray) and v.size == 0 and v.shape != (0, 0):
            v = np.zeros((0, 0), dtype=self.np_dtype)
            v.setflags(write=False)
        return v

    def check(self, v, path):
        if isinstance(v, np.ndarray) and v.shape == (0, 0) and v.dtype == self.np_dtype:
            return
        super().check(v, path)

    def _check_shape(self, shape, path):
        if math.prod(shape) != 0 and tuple(shape) != (3, 3):
            raise FieldError(path, f"shape {tuple(shape)} is neither (3, 3) nor empty")

    def from_wire(self, w, path):
        return self.coerce(super().from_wire(w, path))

    def from_doc(self, d, path):
        return self.coerce(super().from_doc(d, path))


@dataclass(frozen=True)
class Nested(Spec):
    cls: type = object
    doc_type = "record"

    def check(self, v, path):
        if not isinstance(v, self.cls):
            raise FieldError(path, f"expected {self.cls.__name__}, got {_type_name(v)}")

    def coerce(self, v):
        if isinstance(v, dict):
            return self.cls(**v)
        return v

    def to_wire(self, v):
        return record_to_wire(v)

    def from_wire(self, w, path):
        return record_from_wire(self.cls, w, path)

    def from_doc(self, d, path):
        return record_from_doc(self.cls, d, path)


@dataclass(frozen=True)
class List(Spec):
    item: Spec = Spec()
    max_len: int = 100_000
    doc_type = "list"

    def coerce(self, v):
        if isinstance(v, (list, tuple)):
            return tuple(self.item.coerce(x) for x in v)
        return v

    def check(self, v, path):
        if not isinstance(v, tuple):
            raise FieldError(path, f"expected a list, got {_type_name(v)}")
        if len(v) > self.max_len:
            raise FieldError(path, f"more than {self.max_len} items")
        for i, x in enumerate(v):
            self.item.check(x, f"{path}[{i}]")

    def to_wire(self, v):
        return [self.item.to_wire(x) for x in v]

    def from_wire(self, w, path):
        if not isinstance(w, list):
            raise FieldError(path, f"expected a list, got {_type_name(w)}")
        if len(w) > self.max_len:
            raise FieldError(path, f"more than {self.max_len} items")
        return tuple(self.item.from_wire(x, f"{path}[{i}]") for i, x in enumerate(w))

    def from_doc(self, d, path):
        if not isinstance(d, list):
            raise FieldError(path, f"expected a list, got {_type_name(d)}")
        return tuple(self.item.from_doc(x, f"{path}[{i}]") for i, x in enumerate(d))


@dataclass(frozen=True)
class Dict(Spec):
    """A map from names to values of one spec; returned as a plain dict."""

    value: Spec = Spec()
    max_len: int = 1000
    doc_type = "map"

    def coerce(self, v):
        if isinstance(v, dict):
            return {k: self.value.coerce(x) for k, x in v.items()}
        return v

    def check(self, v, path):
        if not isinstance(v, dict):
            raise FieldError(path, f"expected a map, got {_type_name(v)}")
        if len(v) > self.max_len:
            raise FieldError(path, f"more than {self.max_len} entries")
        for k, x in v.items():
            if not isinstance(k, str):
                raise FieldError(path, f"keys must be strings, got {_type_name(k)}")
            self.value.check(x, f"{path}.{k}")

    def to_wire(self, v):
        return {k: self.value.to_wire(x) for k, x in v.items()}

    def from_wire(self, w, path):
        if not isinstance(w, dict):
            raise FieldError(path, f"expected a map, got {_type_name(w)}")
        if len(w) > self.max_len:
            raise FieldError(path, f"more than {self.max_len} entries")
        out = {}
        for k, x in w.items():
            if not isinstance(k, str):
                raise FieldError(path, f"keys must be strings, got {_type_name(k)}")
            out[k] = self.value.from_wire(x, f"{path}.{k}")
        return out

    def from_doc(self, d, path):
        if not isinstance(d, dict):
            raise FieldError(path, f"expected a table, got {_type_name(d)}")
        return {k: self.value.from_doc(x, f"{path}.{k}") for k, x in d.items()}


def fld(spec: Spec, default: Any = MISSING, doc: str = "") -> Any:
    """A dataclass field carrying its spec (and a one-line description for docs)."""
    meta = {"spec": spec, "doc": doc}
    if default is MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict, np.ndarray, Record)):
        return dataclasses.field(default_factory=lambda d=default: spec.coerce(d), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


_SPECS: dict[type, tuple[tuple[dataclasses.Field, Spec], ...]] = {}


def specs(cls: type) -> tuple[tuple[dataclasses.Field, Spec], ...]:
    """The (field, spec) pairs of a record class, in field order (computed once per class)."""
    try:
        return _SPECS[cls]
    except KeyError:
        out = _SPECS[cls] = tuple((f, f.metadata["spec"]) for f in dataclasses.fields(cls)
                                  if "spec" in f.metadata)
        return out


@dataclass(frozen=True, eq=False, kw_only=True)
class Record:
    """A frozen value type whose fields are checked on construction.

    Subclasses may define ``_check(self)`` for invariants across fields (raise FieldError).
    Equality compares every field, arrays element-wise.

    ``DOC_KEYS`` maps a document key to the field it fills, for documents laid out for people
    rather than like the record: a rename (``"id": "robot_id"``), a key read from a sub-table
    (``"laser.mount": "laser_mount"``), one written in the parent table for a nested record
    (``"wheel_radius_m": "encoders.wheel_radius_m"``), or an alias read by its own spec
    (``"angle_min_deg": ("angle_min_rad", Degrees())``). Errors name the key as the document
    spelled it. The wire and :func:`record_to_doc` use the record's own layout.
    """

    DOC_KEYS = {}  # document key -> field name, or (field name, spec reading the key)

    def __post_init__(self) -> None:
        for f, spec in specs(type(self)):
            given = getattr(self, f.name)
            v = spec.coerce(given)
            if v is not given:
                object.__setattr__(self, f.name, v)
            spec.check(v, f.name)
        self._check()

    def _check(self) -> None:
        pass

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_equal(getattr(self, f.name), getattr(other, f.name)) for f, _ in specs(type(self)))

    __hash__ = None  # type: ignore[assignment]

    def replace(self, **changes: Any) -> "Record":
        return dataclasses.replace(self, **changes)


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and bool(np.array_equal(a, b))
        )
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    return a == b


def record_to_wire(rec: Record) -> dict[str, Any]:
    return {f.name: spec.to_wire(getattr(rec, f.name)) for f, spec in specs(type(rec))}


def _build(cls: type, kwargs: dict, path: str) -> Any:
    try:
        return cls(**kwargs)
    except FieldError as e:
        raise (e.under(path) if path else e) from None


def _sub(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _relocate(cls: type, d: dict, path: str) -> tuple[dict, dict[str, str]]:
    """Apply ``cls.DOC_KEYS`` to a document table: the table laid out like the record, and a map
    from each record location filled to the document key that filled it (for error paths)."""
    names = {f.name for f, _ in specs(cls)}
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in d.items()}
    filled: dict[str, str] = {}
    groups = {k.partition(".")[0] for k in cls.DOC_KEYS if "." in k} - names  # e.g. [physics]
    for head in groups:
        if head in out and not isinstance(out[head], dict):
            raise FieldError(_sub(path, head), f"must be a table, got {_type_name(out[head])}")
    for key, target in cls.DOC_KEYS.items():
        target, spec = (target, None) if isinstance(target, str) else target
        head, _, rest = key.partition(".")
        table = out.get(head) if rest else out
        if not isinstance(table, dict) or (rest or key) not in table:
            continue
        v = table.pop(rest or key)
        if spec is not None:
            v = spec.from_doc(v, _sub(path, key))
        t_head, _, t_rest = target.partition(".")
        dest = out.setdefault(t_head, {}) if t_rest else out
        if not isinstance(dest, dict):
            raise FieldError(_sub(path, t_head), f"must be a table, got {_type_name(dest)}")
        if (t_rest or target) in dest:
            raise FieldError(_sub(path, key), f"given twice (also as {target})")
        dest[t_rest or target] = v
        filled[target] = key
    for head in groups & out.keys():
        extra = out.pop(head)
        if extra:
            raise FieldError(_sub(path, f"{head}.{next(iter(extra))}"),
                             "unknown key (check the spelling)")
    return out, filled


def _as_written(e: FieldError, path: str, filled: dict[str, str]) -> FieldError:
    """``e`` with its path spelled as the document wrote it (see :func:`_relocate`)."""
    rel = e.path[len(path) + 1:] if path and e.path.startswith(path + ".") else e.path
    for target, key in filled.items():
        if rel == target or rel.startswith((target + ".", target + "[")):
            return FieldError(_sub(path, key + rel[len(target):]), e.problem)
    return e


def record_from_doc(cls: type, d: Any, path: str = "") -> Any:
    """Build ``cls`` from a document's table (TOML, JSON): missing keys take their defaults,
    unknown keys are errors, arrays are nested lists, ``cls.DOC_KEYS`` places keys laid out
    differently. Raises :class:`FieldError` with the path as the document spells it."""
    if not isinstance(d, dict):
        raise FieldError(path, f"must be a table, got {_type_name(d)}")
    filled: dict[str, str] = {}
    try:
        if cls.DOC_KEYS:
            d, filled = _relocate(cls, d, path)
        known = {f.name for f, _ in specs(cls)}
        for k in d:
            if k not in known:
                raise FieldError(_sub(path, str(k)), "unknown key (check the spelling)")
        kwargs = {}
        for f, spec in specs(cls):
            sub = _sub(path, f.name)
            if f.name in d:
                kwargs[f.name] = spec.from_doc(d[f.name], sub)
            elif f.default is MISSING and f.default_factory is MISSING:
                renamed = [k for k, t in cls.DOC_KEYS.items() if t == f.name and "." not in k]
                raise FieldError(_sub(path, renamed[0]) if renamed else sub,
                                 "missing (the key is required)")
        return _build(cls, kwargs, path)
    except FieldError as e:
        raise _as_written(e, path, filled) if filled else e from None


def record_to_doc(rec: Record) -> dict[str, Any]:
    """A record as a document table (arrays as nested lists, tuples as lists)."""
    def plain(v):
        if isinstance(v, Record):
            return record_to_doc(v)
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v
    return {f.name: plain(getattr(rec, f.name)) for f, _ in specs(type(rec))}


class DocumentError(ValueError):
    """A file that cannot be used: ``{source}: {field}: {problem}`` (the file, the field's path,
    what is wrong)."""

    def __init__(self, field: str, problem: str, source: str = "") -> None:
        self.field, self.problem, self.source = field, problem, source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {problem}" if field else f"{where}{problem}")


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file's top table. Raises :class:`FieldError` with path ``file`` (cannot read) or
    ``toml`` (cannot parse)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise FieldError("file", f"cannot read {p}: {e.strerror or e}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise FieldError("toml", str(e)) from None


def toml_text(rec: Record, header: str = "") -> str:
    """A record as a TOML document; ``header`` becomes its leading comment lines."""
    lines = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    return lines + _NUMBERS.sub(_one_line, tomli_w.dumps(record_to_doc(rec)))


# An array of plain numbers that tomli_w spread over lines (a point inside a list of points).
_NUMBERS = re.compile(r"\[\n(?:\s*[-+0-9.eEinfa]+,\n)+\s*\]")


def _one_line(match: re.Match) -> str:
    return "[" + ", ".join(v.strip().rstrip(",") for v in match.group(0)[1:-1].split("\n")
                           if v.strip()) + "]"


def record_from_wire(cls: type, w: Any, path: str = "") -> Any:
    """Build ``cls`` from its wire map: unknown keys are ignored, missing ones take defaults."""
    if not isinstance(w, dict):
        raise FieldError(path, f"expected a map, got {_type_name(w)}")
    kwargs = {}
    for f, spec in specs(cls):
        sub = f"{path}.{f.name}" if path else f.name
        if f.name in w:
            kwargs[f.name] = spec.from_wire(w[f.name], sub)
        elif f.default is MISSING and f.default_factory is MISSING:
            raise FieldError(sub, "missing")
    return _build(cls, kwargs, path)

