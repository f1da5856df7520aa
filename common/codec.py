"""msgpack codec for the messages of `common.messages`, strict on decode.

Wire format: a msgpack map {"v": schema version, "k": kind, <field>: value...}
with exactly the dataclass's fields.  Anything else raises `MessageError`
with the reason (a `common.reasons.Reason` in ``exc.reason``), so a receiver
can drop and count it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import msgpack
import numpy as np

from common import SCHEMA_VERSION
from common.errors import MessageError
from common.messages import KIND_OF, TYPE_OF, Message
from common.reasons import Reason

_INT_FIELDS = frozenset({"seq"})
_BOOL_FIELDS = frozenset({"contact"})
_FIELDS: dict[str, tuple[str, ...]] = {
    kind: tuple(f.name for f in dataclasses.fields(cls)) for kind, cls in TYPE_OF.items()
}


_PLAIN: dict[str, tuple[tuple[str, type], ...]] = {
    kind: tuple((name, bool if name in _BOOL_FIELDS else int if name in _INT_FIELDS else float) for name in names)
    for kind, names in _FIELDS.items()
}  # each field and the Python type it goes on the wire as


def _plain(value: Any, name: str, kind: type) -> Any:
    """A field value as a plain Python scalar of `kind` (a batch of one is unwrapped)."""
    if isinstance(value, np.ndarray):
        if value.size != 1:
            raise MessageError(
                f"field {name!r} holds {value.size} values; only single messages are encoded", Reason.WRONG_TYPE
            )
        value = value.item()
    elif isinstance(value, np.generic):
        value = value.item()
    return kind(value)


def to_dict(msg: Message) -> dict[str, Any]:
    """The wire map of a message, as plain Python values."""
    kind = KIND_OF[type(msg)]
    out: dict[str, Any] = {"v": SCHEMA_VERSION, "k": kind}
    for name, as_type in _PLAIN[kind]:
        out[name] = _plain(getattr(msg, name), name, as_type)
    return out


def encode(msg: Message) -> bytes:
    """msgpack bytes of one message."""
    return msgpack.packb(to_dict(msg), use_bin_type=True)


def _check_field(kind: str, name: str, value: Any) -> Any:
    if name in _BOOL_FIELDS:
        if not isinstance(value, bool):
            raise MessageError(f"{kind}.{name} must be a boolean, got {type(value).__name__}", Reason.WRONG_TYPE)
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MessageError(f"{kind}.{name} must be a number, got {type(value).__name__}", Reason.WRONG_TYPE)
    if name in _INT_FIELDS:
        if not isinstance(value, int) or value < 0:
            raise MessageError(f"{kind}.{name} must be a non-negative integer, got {value!r}", Reason.BAD_SEQ)
        return value
    if not math.isfinite(value):
        raise MessageError(f"{kind}.{name} is not finite ({value!r})", Reason.NOT_FINITE)
    return float(value)


def from_dict(data: Any) -> Message:
    """Validate a wire map and build its message."""
    if not isinstance(data, dict):
        raise MessageError(f"message must be a map, got {type(data).__name__}", Reason.NOT_MAP)
    version = data.get("v")
    if type(version) is not int or version != SCHEMA_VERSION:  # not True, 1.0 (== 1 in Python)
        raise MessageError(
            f"unknown schema version {version!r} (this build speaks {SCHEMA_VERSION})", Reason.BAD_VERSION
        )
    kind = data.get("k")
    if not isinstance(kind, str) or kind not in TYPE_OF:  # a list is unhashable: TypeError, not MessageError
        raise MessageError(f"unknown message kind {kind!r}; known: {', '.join(sorted(TYPE_OF))}", Reason.UNKNOWN_KIND)
    names = _FIELDS[kind]
    keys = set(data) - {"v", "k"}
    missing, extra = set(names) - keys, keys - set(names)
    if missing:
        raise MessageError(f"{kind} is missing field(s) {', '.join(sorted(missing))}", Reason.MISSING_FIELD)
    if extra:
        raise MessageError(f"{kind} has unknown field(s) {', '.join(sorted(map(str, extra)))}", Reason.EXTRA_FIELD)
    values = {name: _check_field(kind, name, data[name]) for name in names}
    return TYPE_OF[kind](**values)  # type: ignore[no-any-return]


def decode(payload: bytes) -> Message:
    """Parse and validate msgpack bytes; raises MessageError on any defect."""
    try:
        data = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, TypeError) as exc:
        raise MessageError(f"not a msgpack message: {exc}", Reason.NOT_MSGPACK) from exc
    return from_dict(data)
