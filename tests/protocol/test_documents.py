"""Documents (TOML/JSON tables) are read by the same field specs as the wire."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from protocol.schema import (Array, FieldError, Float, List, Nested, Record, Str, Vector, fld,
                             record_from_doc, record_to_doc)


@dataclass(frozen=True, eq=False, kw_only=True)
class Mount(Record):
    pose: tuple = fld(Vector(3), (0.1, 0.0, 0.0))
    sigma_m: float = fld(Float(lo=0.0, lo_open=True), 0.01)


@dataclass(frozen=True, eq=False, kw_only=True)
class Thing(Record):
    name: str = fld(Str(name=True, allow_empty=False))
    mounts: tuple = fld(List(Nested(Mount)), ())
    cov: np.ndarray = fld(Array("<f8", (2, 2)), np.eye(2))


def test_defaults_nested_tables_and_matrices():
    t = record_from_doc(Thing, {"name": "r1", "mounts": [{"pose": [1, 2, 0.5]}, {}],
                                "cov": [[1, 0], [0, 2]]})
    assert t.mounts[0].pose == (1.0, 2.0, 0.5) and t.mounts[1].sigma_m == 0.01
    assert t.cov.dtype == np.float64 and t.cov[1, 1] == 2.0
    assert record_from_doc(Thing, record_to_doc(t)) == t


@pytest.mark.parametrize("doc, path, problem", [
    ({}, "name", "is required"),
    ({"name": "r1", "colour": 1}, "colour", "unknown key"),
    ({"name": "r1", "mounts": [{"pose": [1, 2]}]}, "mounts[0].pose", "3 finite numbers"),
    ({"name": "r1", "mounts": [{"sigma_m": 0}]}, "mounts[0].sigma_m", "must be > 0"),
    ({"name": "r1", "mounts": [{"sigma_m": "x"}]}, "mounts[0].sigma_m", "expected a number"),
    ({"name": "r1", "cov": [[1, 0], [0]]}, "cov", "rows of different lengths"),
    ({"name": "r1", "cov": [1, 0]}, "cov", "shape"),
    ({"name": "a b"}, "name", ""),
    ({"name": "r1", "mounts": {"pose": [1, 2, 3]}}, "mounts", "expected a list"),
])
def test_errors_name_the_field(doc, path, problem):
    with pytest.raises(FieldError) as e:
        record_from_doc(Thing, doc)
    assert e.value.path == path and problem in e.value.problem
