"""A boxpush payload's header (schema, version, stamp, seq) read without decoding the rest.

A recorder needs each payload's sim time and schema, not its fields: unpacking a 230 KB camera
frame, or validating every field of every message at 2,000 messages a second, would cost more
than the recording. boxpush's encoder writes the header fields first (``schema``, ``version``,
``stamp``, ``seq``, in that order), so :func:`read_header` reads them from the first few dozen
bytes with a byte-level match of that layout (about 2 us); a payload laid out otherwise (another
producer's key order) is read with msgpack's streaming unpacker, entry by entry up to the header
fields (about 5 us, more if they come after large entries).

The header is *valid* when the payload is one msgpack map whose ``schema`` names a boxpush
message, whose ``version`` that schema accepts, whose ``stamp`` is a finite number >= 0 and whose
``seq`` is an integer >= 0. That is all that is checked: a payload with a valid header may still
fail protocol.codec.decode on a field. Pure: no I/O.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import msgpack

from protocol.messages import BY_SCHEMA

PREFIX_BYTES = 512  # boxpush's header fields end within the first ~80 bytes
_WANTED = frozenset(("schema", "version", "stamp", "seq"))
_ACCEPTS = {name: cls.ACCEPTS for name, cls in BY_SCHEMA.items()}


@dataclass(frozen=True, slots=True)
class Header:
    schema: str
    version: int
    stamp: float  # sim s
    seq: int


class BadHeader(ValueError):
    """Not a boxpush payload: why, in a few words."""


def _fields(payload: bytes, n_bytes: int) -> dict:
    up = msgpack.Unpacker(raw=False, strict_map_key=True, max_buffer_size=max(n_bytes, 1 << 16))
    up.feed(payload[:n_bytes])
    try:
        n = up.read_map_header()
    except msgpack.OutOfData:
        raise
    except Exception as e:
        raise BadHeader(f"not a msgpack map ({type(e).__name__})") from None
    out = {}
    for _ in range(n):
        k = up.unpack()
        if k in _WANTED:
            out[k] = up.unpack()
            if len(out) == len(_WANTED):
                break
        else:
            up.skip()
    return out


_F64 = struct.Struct(">d")
_UINT = {0xcc: struct.Struct(">B"), 0xcd: struct.Struct(">H"), 0xce: struct.Struct(">I"),
         0xcf: struct.Struct(">Q")}


def _boxpush_layout(p: bytes) -> tuple | None:
    """The header as boxpush's encoder lays it out: a map whose first entries are ``schema``
    (a str), ``version`` (a small int), ``stamp`` (a float64) and ``seq`` (an unsigned int), in
    that order; None for any other layout (then read generally)."""
    b0 = p[0] if p else 0
    i = 1 if 0x80 <= b0 <= 0x8f else 3 if b0 == 0xde else 0
    if not i or p[i:i + 7] != b"\xa6schema":
        return None
    i += 7
    n = p[i] if i < len(p) else 0
    if 0xa0 <= n <= 0xbf:
        n, i = n & 0x1f, i + 1
    elif n == 0xd9 and i + 1 < len(p):
        n, i = p[i + 1], i + 2
    else:
        return None
    try:
        schema = p[i:i + n].decode()
    except UnicodeDecodeError:
        return None
    i += n
    if p[i:i + 8] != b"\xa7version" or i + 8 >= len(p) or p[i + 8] > 0x7f:
        return None
    version, i = p[i + 8], i + 9
    if p[i:i + 7] != b"\xa5stamp\xcb" or len(p) < i + 15:
        return None
    stamp, i = _F64.unpack_from(p, i + 7)[0], i + 15
    if p[i:i + 4] != b"\xa3seq" or i + 4 >= len(p):
        return None
    c, i = p[i + 4], i + 5
    if c <= 0x7f:
        return schema, version, stamp, c
    u = _UINT.get(c)
    if u is None or len(p) < i + u.size:
        return None
    return schema, version, stamp, u.unpack_from(p, i)[0]


def read_header(payload: bytes) -> Header:
    """The header of a boxpush payload; :class:`BadHeader` if it has no valid one."""
    fast = _boxpush_layout(payload)
    if fast is not None:
        schema, version, stamp, seq = fast
        accepts = _ACCEPTS.get(schema)
        if accepts is not None and version in accepts and math.isfinite(stamp) and stamp >= 0:
            return Header(schema, version, stamp, seq)
    return _read_general(payload)


def _read_general(payload: bytes) -> Header:
    try:
        try:
            f = _fields(payload, PREFIX_BYTES)
        except msgpack.OutOfData:
            if len(payload) <= PREFIX_BYTES:
                raise BadHeader("truncated msgpack") from None
            f = _fields(payload, len(payload))
    except msgpack.OutOfData:
        raise BadHeader("truncated msgpack") from None
    except BadHeader:
        raise
    except Exception as e:  # msgpack raises several unrelated types on garbage
        raise BadHeader(f"not a msgpack payload ({type(e).__name__})") from None
    schema, version, stamp, seq = (f.get(k) for k in ("schema", "version", "stamp", "seq"))
    accepts = _ACCEPTS.get(schema) if isinstance(schema, str) else None
    if accepts is None:
        raise BadHeader(f"unknown schema {schema!r}")
    if isinstance(version, bool) or version not in accepts:
        raise BadHeader(f"{schema} version {version!r} not accepted")
    if isinstance(stamp, bool) or not isinstance(stamp, (int, float)) or not (
            math.isfinite(stamp) and stamp >= 0):
        raise BadHeader(f"stamp {stamp!r} is not a finite number >= 0")
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise BadHeader(f"seq {seq!r} is not an integer >= 0")
    return Header(schema, version, float(stamp), seq)
