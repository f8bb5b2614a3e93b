"""The one codec for every message: pydantic JSON with a typed encoding string."""

from __future__ import annotations

from typing import TypeVar

from pydantic import BaseModel, ValidationError

from protocol.errors import InvalidArgumentError

M = TypeVar("M", bound=BaseModel)

MAX_PAYLOAD_BYTES = 64 << 10
"""Largest request a service parses. No command needs more than a few hundred bytes, and
parsing a megabyte of hostile JSON holds the GIL long enough (~0.3 s here) to starve a control
loop in the same process: such payloads are refused unread."""
MAX_REPLY_BYTES = 64 << 20
"""Largest reply a client parses (job results carry calibrations and their observations)."""


def encoding_of(model: type[BaseModel] | BaseModel) -> str:
    """``application/json;trusbot.v1.<Model>`` (DESIGN.md, wire contract)."""
    cls = model if isinstance(model, type) else type(model)
    return f"application/json;trusbot.v1.{cls.__name__}"


def encode(model: BaseModel) -> bytes:
    return model.model_dump_json().encode()


def _describe(err: ValidationError) -> str:
    parts = []
    for e in err.errors(include_url=False)[:5]:
        loc = ".".join(str(x) for x in e["loc"]) or "<body>"
        parts.append(f"field '{loc}': {e['msg']}")
    return "; ".join(parts)


def decode(payload: bytes | None, model: type[M], max_bytes: int = MAX_PAYLOAD_BYTES) -> M:
    """Parse ``payload`` into ``model`` or raise InvalidArgumentError naming the bad field.

    An empty payload is read as ``{}`` so that commands without arguments need none.
    """
    raw = payload or b"{}"
    if len(raw) > max_bytes:
        raise InvalidArgumentError(
            f"payload of {len(raw)} bytes exceeds the limit of {max_bytes} bytes",
            {"field": "<body>", "limit": max_bytes},
        )
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        fields = [".".join(str(x) for x in e["loc"]) for e in exc.errors(include_url=False)]
        raise InvalidArgumentError(
            f"invalid {model.__name__}: {_describe(exc)}", {"fields": fields}
        ) from None
