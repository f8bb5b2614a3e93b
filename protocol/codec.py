"""The one codec for every message: pydantic JSON with a typed encoding string."""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from protocol.errors import InvalidArgumentError, OutOfLimitsError, TrusbotError
from protocol.limits import RequestLimits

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


def _plain(ctx: dict[str, Any] | None) -> dict[str, Any]:
    return {k: v for k, v in (ctx or {}).items()
            if isinstance(v, str | int | float | bool) or v is None}


def door_refusal(model: type[BaseModel], exc: ValidationError) -> TrusbotError:
    """The protocol error of a failed validation: ``out_of_limits`` or ``invalid_argument``,
    its message and details naming the field and, where there is one, the limit."""
    errors = exc.errors(include_url=False)
    fields = [".".join(str(x) for x in e["loc"]) for e in errors]
    first = errors[0] if errors else None
    if first is not None and first["type"] in ("out_of_limits", "invalid_argument"):
        details = _plain(first.get("ctx"))
        details.setdefault("field", fields[0] or "<body>")
        details["fields"] = [str(details["field"])]
        cls = OutOfLimitsError if first["type"] == "out_of_limits" else InvalidArgumentError
        return cls(f"invalid {model.__name__}: {first['msg']}", details)
    details = {"fields": fields, "field": (fields[0] or "<body>") if fields else "<body>"}
    if first is not None:
        limit = _plain(first.get("ctx"))
        if limit:
            details["limit"] = limit
    return InvalidArgumentError(f"invalid {model.__name__}: {_describe(exc)}", details)


def decode(payload: bytes | None, model: type[M], max_bytes: int = MAX_PAYLOAD_BYTES,
           limits: RequestLimits | None = None) -> M:
    """Parse ``payload`` into ``model`` or raise InvalidArgumentError/OutOfLimitsError naming
    the bad field and the limit. ``limits``: the service's configuration-dependent bounds
    (``protocol.limits``), checked by the models' own validators.

    An empty payload is read as ``{}`` so that commands without arguments need none.
    """
    raw = payload or b"{}"
    if len(raw) > max_bytes:
        raise InvalidArgumentError(
            f"payload of {len(raw)} bytes exceeds the limit of {max_bytes} bytes",
            {"field": "<body>", "limit": max_bytes},
        )
    try:
        return model.model_validate_json(
            raw, context={"limits": limits} if limits is not None else None)
    except ValidationError as exc:
        raise door_refusal(model, exc) from None
