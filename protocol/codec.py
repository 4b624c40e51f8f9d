"""msgpack encoding and validating decoding of boxpush messages.

A payload is a msgpack map ``{"schema": "boxpush.Scan", "version": 1, <fields>...}``; numpy
arrays are ``{"dtype", "shape", "data"}`` maps with raw little-endian bytes (protocol/schema.py).
The Zenoh encoding is ``application/msgpack;<schema>`` (:func:`encoding_of`).

:func:`decode` refuses oversized payloads before unpacking, then checks the schema name, the
version, and every field (types, shapes, finiteness, ranges, covariance symmetry and PSD).
Every failure raises a :class:`DecodeError`; no other exception escapes it.

Versioning: an additive change (a new field with a default) keeps the version; decoders ignore
fields they do not know and fill missing ones with defaults. A breaking change bumps
``VERSION`` and keeps the previous version in ``ACCEPTS`` for a release.
"""

from __future__ import annotations

from typing import TypeVar

import msgpack

from .messages import BY_SCHEMA, Message
from .schema import FieldError, record_from_wire, record_to_wire

DEFAULT_MAX_BYTES = 8 * 1024 * 1024
ENCODING_PREFIX = "application/msgpack"

M = TypeVar("M", bound=Message)


class DecodeError(ValueError):
    """Base of every decoding failure."""


class PayloadTooLarge(DecodeError):
    """The payload exceeds the size limit; it was not unpacked."""


class MalformedPayload(DecodeError):
    """Not a msgpack map (random bytes, truncation, trailing data, wrong top-level type)."""


class UnknownSchema(DecodeError):
    """The schema name is missing or not one this decoder knows (or not the one expected)."""


class UnsupportedVersion(DecodeError):
    """A known schema at a version this decoder does not accept."""


class InvalidField(DecodeError):
    """A field with the wrong type, shape or value; ``field`` names it."""

    def __init__(self, schema: str, err: FieldError):
        self.schema = schema
        self.field = err.path
        super().__init__(f"{schema}: {err}")


def encoding_of(msg_or_cls: Message | type[Message]) -> str:
    """The Zenoh encoding string for a message or message class."""
    return f"{ENCODING_PREFIX};{msg_or_cls.SCHEMA}"


def encode(msg: Message) -> bytes:
    """Encode a message as msgpack bytes."""
    if not isinstance(msg, Message) or not msg.SCHEMA:
        raise TypeError(f"not a boxpush message: {type(msg).__name__}")
    body = {"schema": msg.SCHEMA, "version": msg.VERSION}
    body.update(record_to_wire(msg))
    return msgpack.packb(body, use_bin_type=True)


def decode(
    payload: bytes | bytearray | memoryview,
    expected: type[M] | None = None,
    *,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> M:
    """Decode and validate one payload; ``expected`` restricts it to one message type."""
    try:
        n = len(payload)
    except TypeError:
        raise MalformedPayload(f"payload must be bytes, got {type(payload).__name__}") from None
    if n > max_bytes:
        raise PayloadTooLarge(f"payload of {n} bytes exceeds the limit of {max_bytes} bytes")
    try:
        body = msgpack.unpackb(
            bytes(payload), raw=False, strict_map_key=True, use_list=True
        )
    except Exception as e:  # msgpack raises several unrelated types
        raise MalformedPayload(f"not a msgpack payload: {type(e).__name__}: {e}") from None
    if not isinstance(body, dict):
        raise MalformedPayload(f"payload is a {type(body).__name__}, not a map")
    schema = body.get("schema")
    cls = BY_SCHEMA.get(schema) if isinstance(schema, str) else None
    if cls is None:
        raise UnknownSchema(f"unknown schema {schema!r}")
    if expected is not None and cls is not expected:
        raise UnknownSchema(f"expected {expected.SCHEMA}, got {schema}")
    version = body.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version not in cls.ACCEPTS:
        raise UnsupportedVersion(f"{schema} version {version!r} not in {list(cls.ACCEPTS)}")
    try:
        return record_from_wire(cls, body)
    except FieldError as e:
        raise InvalidField(schema, e) from None
    except Exception as e:  # a bug in a check must still surface as a decode failure
        raise InvalidField(schema, FieldError("", f"{type(e).__name__}: {e}")) from None
