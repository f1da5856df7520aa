"""The MCAP schemas of a run's files: names, JSON Schemas, and state records as plain scalars.

Messages are the msgpack bytes of `common.codec.encode` (message encoding
"msgpack"); each message topic's schema is a JSON Schema built from the
dataclasses of `common.messages` ("teleop.master_state", "teleop.slave_state",
"teleop.wave"); loop-rate state records are msgpack maps of scalars
("teleop.state").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from numbers import Integral
from typing import Any

import numpy as np

from common import SCHEMA_VERSION, codec
from common.messages import KIND_OF, TYPE_OF, Message

PROFILE = "teleop"
MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
STATE_SCHEMA = "teleop.state"


def schema_name(kind: str) -> str:
    """MCAP schema name of a message kind ("wave" -> "teleop.wave")."""
    return f"teleop.{kind}"


def schema_name_of(msg: Message) -> str:
    """MCAP schema name of a message object."""
    return schema_name(KIND_OF[type(msg)])


_JSON_TYPE = {bool: "boolean", int: "integer", float: "number"}


def _message_json_schema(kind: str, cls: type) -> dict[str, Any]:
    """JSON Schema of one kind; field types are those the codec puts on the wire."""
    zero = cls(**{f.name: 0 for f in dataclasses.fields(cls)})
    wire = codec.to_dict(zero)  # the codec decides which field is int, bool or float
    props: dict[str, Any] = {
        "v": {"type": "integer", "const": SCHEMA_VERSION, "description": "schema version"},
        "k": {"type": "string", "const": kind, "description": "message kind"},
    }
    for f in dataclasses.fields(cls):
        prop: dict[str, Any] = {"type": _JSON_TYPE[type(wire[f.name])]}
        if f.name == "seq":
            prop["minimum"] = 0
        props[f.name] = prop
    doc = (cls.__doc__ or kind).strip().splitlines()[0]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": schema_name(kind),
        "description": doc,
        "type": "object",
        "properties": props,
        "required": list(props),
        "additionalProperties": False,
    }


STATE_JSON_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": STATE_SCHEMA,
    "description": "Loop-rate state of a node: named scalars (positions, velocities, torques, internals)",
    "type": "object",
    "additionalProperties": {"type": ["number", "integer", "boolean"]},
}

JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    **{schema_name(kind): _message_json_schema(kind, cls) for kind, cls in TYPE_OF.items()},
    STATE_SCHEMA: STATE_JSON_SCHEMA,
}
"""JSON Schema of every schema name the recorder knows."""


_PLAIN = (bool, int, float)


def plain_state(values: Mapping[str, Any]) -> dict[str, float | int | bool]:
    """State values as plain Python scalars that msgpack packs (NumPy scalars unwrapped)."""
    out: dict[str, float | int | bool] = {}
    for key, value in values.items():
        if not isinstance(key, str):
            raise TypeError(f"state key {key!r} must be a string")
        if isinstance(value, np.ndarray):
            if value.size != 1:
                raise ValueError(f"state value {key!r} holds {value.size} values; only scalars are recorded")
            value = value.item()
        elif isinstance(value, np.generic):
            value = value.item()
        if type(value) in _PLAIN:  # plain already (an exact type test is cheaper than the ABCs below)
            out[key] = value
        elif isinstance(value, Integral):
            out[key] = int(value)
        elif isinstance(value, float | int):
            out[key] = float(value)
        else:
            raise TypeError(f"state value {key!r} must be a number or boolean, got {type(value).__name__}")
    return out
