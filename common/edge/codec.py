"""Encoding and decoding of wire messages: msgpack maps of the pydantic models."""

from __future__ import annotations

from typing import TypeVar

import msgpack
from pydantic import BaseModel, ValidationError

from common.edge.messages import SCHEMA_VERSION

__all__ = ["DecodeError", "encode", "decode", "decode_keyed", "encode_map", "decode_map"]

M = TypeVar("M", bound=BaseModel)


class DecodeError(ValueError):
    """A payload that is not a valid message; ``reason`` says why."""

    def __init__(self, model: str, reason: str):
        super().__init__(f"bad {model} payload: {reason}")
        self.model = model
        self.reason = reason


def encode(msg: BaseModel) -> bytes:
    """msgpack bytes of a message (tuples become arrays)."""
    return msgpack.packb(msg.model_dump(mode="json"), use_bin_type=True)


def decode(payload: bytes, model: type[M]) -> M:
    """Validate ``payload`` as ``model``; raise :class:`DecodeError` with the reason."""
    try:
        data = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:                         # msgpack raises several types
        raise DecodeError(model.__name__, f"not msgpack ({exc.__class__.__name__}: {exc})") from None
    if not isinstance(data, dict):
        raise DecodeError(model.__name__, f"expected a map, got {type(data).__name__}")
    if data.get("v") != SCHEMA_VERSION:
        raise DecodeError(model.__name__, f"unsupported schema version {data.get('v')!r} "
                                          f"(this node speaks {SCHEMA_VERSION})")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errs = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or '(root)'}: {e['msg']}"
                         for e in exc.errors()[:5])
        raise DecodeError(model.__name__, errs) from None


def decode_keyed(payload: bytes, model: type[M], key: str, id_field: str, position: int = 3) -> M:
    """:func:`decode`, then check that ``id_field`` equals the id in segment ``position`` of ``key``."""
    msg = decode(payload, model)
    parts = str(key).split("/")
    if len(parts) <= position or getattr(msg, id_field) != parts[position]:
        raise DecodeError(model.__name__, f"{id_field} {getattr(msg, id_field)!r} does not match the key")
    return msg


def encode_map(data: dict) -> bytes:
    """A plain msgpack map (query replies)."""
    return msgpack.packb(data, use_bin_type=True)


def decode_map(payload: bytes) -> dict:
    """A plain msgpack map (a query reply); :class:`DecodeError` for anything else."""
    try:
        data = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:                         # msgpack raises several types
        raise DecodeError("map", f"not msgpack ({exc.__class__.__name__}: {exc})") from None
    if not isinstance(data, dict):
        raise DecodeError("map", f"expected a map, got {type(data).__name__}")
    return data
