"""JSON Schemas (draft 2020-12) of the boxpush messages, generated from their field specs.

An MCAP file stores each raw boxpush channel as msgpack (message encoding ``msgpack``) with a
schema of encoding ``jsonschema``: what this module makes from protocol/schema.py's specs, so
the file describes itself and a viewer can list and plot the fields.

How each spec becomes a schema:

* ``Float``: ``{"type": "number"}`` with ``minimum``/``maximum`` (``exclusiveMinimum``/
  ``exclusiveMaximum`` for open ends); its unit goes in the description as ``[unit]``. msgpack
  floats are always finite in a valid message; JSON Schema has no NaN to exclude.
* ``Int``: ``{"type": "integer"}`` with its bounds. ``Bool``: ``{"type": "boolean"}``.
* ``Str``: ``{"type": "string", "maxLength": ...}``; a key-safe name adds the key chunk
  ``pattern`` (or the empty string where allowed), a closed set an ``enum``.
* ``Array``: the wire's ``{"dtype", "shape", "data"}`` map: ``dtype`` a ``const`` (little-endian
  spelling, ``|u1`` for bytes), ``shape`` a list of that many non-negative integers with the
  fixed ones as ``const``, ``data`` the raw bytes. JSON has no bytes: ``data`` is a string with
  ``contentEncoding: base64`` (what a msgpack ``bin`` becomes when shown as JSON).
* ``Covariance``: an ``<f8`` array of shape ``[3, 3]``; an optional one also takes any shape
  with a zero in it (empty: "not given").
* ``Nested``: a ``$ref`` to ``#/$defs/<Record>``; ``List``: ``array`` with ``items`` and
  ``maxItems``; ``Dict``: ``object`` with ``additionalProperties`` and ``maxProperties``.

A message schema requires ``schema`` (a ``const``), ``version`` (an ``enum`` of the accepted
versions) and every field without a default. Unknown properties are allowed, as decoders
ignore them (docs/protocol.md, Versioning). Invariants across fields (a scan's length against
its angles, a covariance's symmetry and positive semi-definiteness, an image's shape against
``width`` and ``height``) are not expressible here: protocol.codec.decode checks them.

Pure: no I/O. :func:`message_schema` returns a dict; :func:`schema_bytes` its JSON, cached.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from typing import Any

from protocol import keys
from protocol import messages as m
from protocol.schema import (Array, Bool, Covariance, Dict, Float, Int, List, Nested,
                             OptionalCovariance, Spec, Str, Vector, specs)

DRAFT = "https://json-schema.org/draft/2020-12/schema"
NAME_PATTERN = keys._NAME.pattern  # one key chunk: letters, digits, '_' or '-'
BYTES = {"type": "string", "contentEncoding": "base64",
         "contentMediaType": "application/octet-stream",
         "description": "raw little-endian bytes in C order (msgpack bin)"}


def _doc(spec: Spec, doc: str) -> dict[str, Any]:
    unit = getattr(spec, "unit", "")
    text = f"{doc} [{unit}]" if unit and unit != "1" else doc
    return {"description": text} if text else {}


def _number(spec: Float | Int, kind: str) -> dict[str, Any]:
    out: dict[str, Any] = {"type": kind}
    if spec.lo is not None:
        out["exclusiveMinimum" if getattr(spec, "lo_open", False) else "minimum"] = spec.lo
    if spec.hi is not None:
        out["exclusiveMaximum" if getattr(spec, "hi_open", False) else "maximum"] = spec.hi
    return out


def _string(spec: Str) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "string", "maxLength": spec.max_len}
    if spec.choices is not None:
        out["enum"] = list(spec.choices)
    elif spec.name:
        out["pattern"] = f"^$|{NAME_PATTERN}" if spec.allow_empty else NAME_PATTERN
    elif not spec.allow_empty:
        out["minLength"] = 1
    return out


def _wire_dtype(spec: Array) -> str:
    dt = spec.np_dtype
    return dt.str if dt.itemsize == 1 else dt.newbyteorder("<").str


def _array(spec: Array) -> dict[str, Any]:
    if isinstance(spec, OptionalCovariance):
        shape: dict[str, Any] = {"anyOf": [
            {"const": [3, 3]},
            {"type": "array", "items": {"type": "integer", "minimum": 0},
             "contains": {"const": 0}},
        ]}
    else:
        shape = {"type": "array", "minItems": len(spec.shape), "maxItems": len(spec.shape),
                 "prefixItems": [{"type": "integer", "minimum": 0} if s is None else {"const": s}
                                 for s in spec.shape],
                 "items": False}
    return {"type": "object", "required": ["dtype", "shape", "data"],
            "properties": {"dtype": {"const": _wire_dtype(spec)}, "shape": shape,
                           "data": dict(BYTES)}}


def spec_schema(spec: Spec, defs: dict[str, Any]) -> dict[str, Any]:
    """The JSON Schema of one field spec; nested records are added to ``defs`` by name."""
    if isinstance(spec, Float):
        return _number(spec, "number")
    if isinstance(spec, Int):
        return _number(spec, "integer")
    if isinstance(spec, Bool):
        return {"type": "boolean"}
    if isinstance(spec, Str):
        return _string(spec)
    if isinstance(spec, (Array, Covariance)):
        return _array(spec)
    if isinstance(spec, Vector):
        return {"type": "array", "items": {"type": "number"}, "minItems": spec.n,
                "maxItems": spec.n}
    if isinstance(spec, Nested):
        name = spec.cls.__name__
        if name not in defs:
            defs[name] = {}  # placeholder: a record that (indirectly) contains itself
            defs[name] = _record(spec.cls, defs)
        return {"$ref": f"#/$defs/{name}"}
    if isinstance(spec, List):
        return {"type": "array", "items": spec_schema(spec.item, defs), "maxItems": spec.max_len}
    if isinstance(spec, Dict):
        return {"type": "object", "additionalProperties": spec_schema(spec.value, defs),
                "maxProperties": spec.max_len}
    raise TypeError(f"no JSON Schema for spec {type(spec).__name__}")


def _required(f) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def _record(cls: type, defs: dict[str, Any]) -> dict[str, Any]:
    props: dict[str, Any] = {}
    required: list[str] = []
    for f, spec in specs(cls):
        props[f.name] = {**spec_schema(spec, defs), **_doc(spec, f.metadata.get("doc", ""))}
        if _required(f):
            required.append(f.name)
    out: dict[str, Any] = {"type": "object", "properties": props, "required": required}
    if cls.__doc__:
        out["description"] = " ".join(cls.__doc__.split())
    return out


def message_schema(cls: type[m.Message]) -> dict[str, Any]:
    """The JSON Schema of one message type's msgpack payload."""
    defs: dict[str, Any] = {}
    body = _record(cls, defs)
    body["properties"] = {
        "schema": {"const": cls.SCHEMA, "description": "schema name"},
        "version": {"enum": list(cls.ACCEPTS), "description": "schema version"},
        **body["properties"],
    }
    body["required"] = ["schema", "version", *body["required"]]
    out = {"$schema": DRAFT, "$id": f"urn:boxpush:{cls.SCHEMA}:v{cls.VERSION}",
           "title": cls.SCHEMA, **body}
    if defs:
        out["$defs"] = defs
    return out


@functools.cache
def schema_bytes(schema_name: str) -> bytes:
    """The JSON text of the schema named ``schema_name`` (e.g. ``boxpush.Scan``), UTF-8.
    Raises KeyError for a name that is not a boxpush message."""
    return json.dumps(message_schema(m.BY_SCHEMA[schema_name]), sort_keys=True).encode()
