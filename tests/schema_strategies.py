"""Hypothesis strategies generated from the request models' JSON schemas (pydantic's
``model_json_schema``), for the property tests and bench/robustness.py.

Each field draws either a value its schema allows (within its bounds, on them, one ulp off)
or a hostile one: extreme floats (subnormals, ±1e308, the largest double, -0.0), huge
integers, long and path-like strings, wrong types; a required field is sometimes left out and
an unknown field sometimes added. A request is sent as the JSON text a client would put on
the wire (``json.dumps``), so what the service sees is what a third-party integrator can send.
"""

from __future__ import annotations

import json
import math
from typing import Any

from hypothesis import strategies as st
from pydantic import BaseModel

EXTREME_FLOATS = (0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1e-300, -1e-300, 1e-9,
                  0.5, 1.0, -1.0, 1e6, 1e308, -1e308, 1.7976931348623157e308,
                  -1.7976931348623157e308)
HUGE_INTS = (-1, 2**31, 2**53 + 1, 2**63, -(2**63), 2**64, 2**70, -(2**70), 10**30)
HOSTILE_STRINGS = ("", ".", "..", "../escape", "/etc/passwd", "a/b", "*", "**", "$*", "x" * 4000,
                   "\u0000", "é" * 300, "robot/cmd/stop/ws1")
UNKNOWN_FIELDS = ("turbo", "report_dir", "path", "__class__", "speed", "")

json_scalar = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70),
    st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=20))
json_value = st.recursive(
    json_scalar,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=3),
    max_leaves=8)


def _resolve(node: dict[str, Any], defs: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in node:
        node = defs[node["$ref"].rsplit("/", 1)[-1]]
    return node


def _number(node: dict[str, Any], integer: bool, hostile: bool) -> st.SearchStrategy[Any]:
    lo = node.get("minimum", node.get("exclusiveMinimum"))
    hi = node.get("maximum", node.get("exclusiveMaximum"))
    edges: list[Any] = []  # on the bounds (allowed unless exclusive) and just outside
    for b in (lo, hi):
        if b is None:
            continue
        if integer:
            edges += [int(b) - 1, int(b), int(b) + 1]
        else:
            edges += [b, math.nextafter(b, -math.inf), math.nextafter(b, math.inf)]
    if integer:
        inside = st.integers(int(lo) if lo is not None else -(2**40),
                             int(hi) if hi is not None else 2**40)
        if not hostile:
            return inside
        return st.one_of(st.sampled_from(edges or [0]), st.sampled_from(HUGE_INTS),
                         st.floats(-10, 10, allow_nan=False))
    inside_f = st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_infinity=False,
                         exclude_min="exclusiveMinimum" in node,
                         exclude_max="exclusiveMaximum" in node)
    if not hostile:
        return inside_f
    return st.one_of(st.sampled_from(edges or [0.0]), st.sampled_from(EXTREME_FLOATS),
                     st.floats(allow_nan=False, allow_infinity=False))


def _string(node: dict[str, Any], hostile: bool) -> st.SearchStrategy[Any]:
    if hostile:
        return st.one_of(st.sampled_from(HOSTILE_STRINGS), st.text(max_size=80))
    pattern = node.get("pattern")
    if pattern is not None:
        return st.from_regex(pattern, fullmatch=True)
    return st.text(min_size=node.get("minLength", 0),
                   max_size=min(node.get("maxLength", 40), 200))


def value_for(node: dict[str, Any], defs: dict[str, Any],
              hostile: bool = False) -> st.SearchStrategy[Any]:
    """A value for the schema ``node``: one it allows, or (``hostile``) one at or beyond its
    bounds, of an extreme size or of another type."""
    node = _resolve(node, defs)
    if "anyOf" in node:
        return st.one_of(*(value_for(n, defs, hostile) for n in node["anyOf"]))
    if "enum" in node:
        if hostile:
            return st.one_of(st.sampled_from(HOSTILE_STRINGS), json_scalar)
        return st.sampled_from(node["enum"])
    if "const" in node:
        return json_scalar if hostile else st.just(node["const"])
    kind = node.get("type")
    if kind == "number":
        return _number(node, integer=False, hostile=hostile)
    if kind == "integer":
        return _number(node, integer=True, hostile=hostile)
    if kind == "string":
        return _string(node, hostile)
    if kind == "boolean":
        return st.sampled_from([0, 1, "true", None]) if hostile else st.booleans()
    if kind == "null":
        return json_scalar if hostile else st.none()
    if kind == "array":
        lo, hi = node.get("minItems", 0), node.get("maxItems", 8)
        if hostile:
            items = st.one_of(value_for(node.get("items", {}), defs, True),
                              value_for(node.get("items", {}), defs, False))
            return st.one_of(st.lists(items, min_size=max(0, lo - 1), max_size=min(hi + 1, 21)),
                             json_scalar)
        return st.lists(value_for(node.get("items", {}), defs), min_size=lo,
                        max_size=min(hi, 20))
    if kind == "object" and "properties" in node:
        return _object(node, defs, {})
    return json_value


def _object(node: dict[str, Any], defs: dict[str, Any],
            overrides: dict[str, st.SearchStrategy[Any]]) -> st.SearchStrategy[dict[str, Any]]:
    """Per request a mode: every field allowed (40 %), a few hostile (40 %), many (20 %)."""
    props: dict[str, Any] = node.get("properties", {})
    required = set(node.get("required", []))

    @st.composite
    def build(draw: st.DrawFn) -> dict[str, Any]:
        mode = draw(st.integers(0, 9))
        p_hostile = 0 if mode < 4 else (15 if mode < 8 else 50)  # percent per field
        out: dict[str, Any] = {}
        for name, sub in props.items():
            keep = draw(st.integers(0, 99)) < (97 if name in required else 50)
            if not keep and not (p_hostile and draw(st.integers(0, 99)) < 5):
                if name in required and p_hostile == 0:
                    keep = True  # the all-allowed mode leaves nothing required out
                else:
                    continue
            hostile = p_hostile > 0 and draw(st.integers(0, 99)) < p_hostile
            if name in overrides and not hostile:
                out[name] = draw(overrides[name])
            else:
                out[name] = draw(value_for(sub, defs, hostile))
        if p_hostile and draw(st.integers(0, 9)) == 0:
            out[draw(st.sampled_from(UNKNOWN_FIELDS))] = draw(json_scalar)
        return out

    return build()


def request_dicts(model: type[BaseModel],
                  overrides: dict[str, st.SearchStrategy[Any]] | None = None,
                  ) -> st.SearchStrategy[dict[str, Any]]:
    """Request bodies for ``model`` (``overrides``: strategies for some fields, e.g. joint
    goals drawn within the robot's limits so that some requests are valid)."""
    schema = model.model_json_schema()
    return _object(schema, schema.get("$defs", {}), overrides or {})


def request_payloads(model: type[BaseModel],
                     overrides: dict[str, st.SearchStrategy[Any]] | None = None,
                     ) -> st.SearchStrategy[bytes]:
    """:func:`request_dicts` as JSON bytes, and now and then a body that is no object."""
    body = request_dicts(model, overrides).map(lambda d: json.dumps(d).encode())
    return st.one_of(body, body, body, body, body, body, body, body, body,
                     json_value.map(lambda v: json.dumps(v).encode()))
