"""The JSON Schemas of log format v1: loaded from package data, compiled once.

One file per message type, ``rfgraph/io/schemas/<schema name>.json`` (draft 2020-12). The
writer stores a schema's bytes in the MCAP file as is; the reader validates every message
against the compiled schema (``fastjsonschema``, a few microseconds per message) before a
record is built; a violation becomes a one-line reason.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from functools import cache
from importlib import resources
from typing import Any

import fastjsonschema

from rfgraph.errors import RecordError
from rfgraph.model import SCHEMA_NAMES

SCHEMA_ENCODING = "jsonschema"
"""MCAP schema encoding of every rfgraph schema."""


@cache
def schema_bytes(name: str) -> bytes:
    """The schema file of message type ``name`` (e.g. ``"rfgraph.Tdoa"``), as shipped.

    Raises:
        KeyError: ``name`` is not a message type of log format v1.
    """
    if name not in SCHEMA_NAMES:
        raise KeyError(f"no rfgraph schema named {name!r}")
    return (resources.files("rfgraph.io") / "schemas" / f"{name}.json").read_bytes()


@cache
def schema(name: str) -> dict[str, Any]:
    """The parsed schema of message type ``name``."""
    return json.loads(schema_bytes(name))


@cache
def validator(name: str) -> Callable[[Any], None]:
    """The compiled validator of message type ``name`` (compiled on first use, then cached).

    The validator takes one decoded JSON message and raises :class:`RecordError` when it
    breaks the schema, with a short reason that names the field, e.g.
    ``"sigma must be bigger than 0"`` or ``"missing field stamp"``.
    """
    compiled = fastjsonschema.compile(schema(name))

    def validate(obj: Any) -> None:
        try:
            compiled(obj)
        except fastjsonschema.JsonSchemaValueException as exc:
            raise RecordError(_reason(name, exc, obj)) from None

    return validate


def _reason(name: str, exc: fastjsonschema.JsonSchemaValueException, obj: Any) -> str:
    """A short reason for a schema violation, naming the field rather than ``data.x``."""
    top = schema(name)
    if exc.name == "data" and isinstance(obj, dict):
        # fastjsonschema checks oneOf before required: report a missing field first.
        missing = [k for k in top["required"] if k not in obj]
        if missing:
            return f"missing field {missing[0]}"
        if exc.rule == "oneOf":
            names = [branch["required"][0] for branch in top["oneOf"]]
            return f"needs exactly one of {' or '.join(names)}"
    if exc.name == "data" and exc.rule == "type":
        return "not a JSON object"
    where = exc.name or "data"
    field = where.removeprefix("data").removeprefix(".")
    return f"{field} {(exc.message or '').removeprefix(where).strip()}"
