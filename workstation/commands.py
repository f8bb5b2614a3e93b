"""The browser's commands: each one's arguments as a model, checked before anything runs.

A browser sends ``{"t": "cmd", "id": N, "name": NAME, "args": {...}}``. ``args`` is validated
against ``BROWSER_COMMANDS[NAME]`` first: unknown fields, wrong types and non-finite numbers
are refused as ``invalid_argument`` naming the field, and no service is called. The physical
bounds (speed scale, scan range and step, counts) are the service request models' own
(``protocol.messages``), checked when the command builds its request: one place for them.
``null`` (what a browser sends for an empty number box) means "the default".
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from protocol.errors import InvalidArgumentError

BrowserFloat = Annotated[float, Field(allow_inf_nan=False)]


class BrowserArgs(BaseModel):
    """Arguments of one browser command (none by default)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class InterlockArgs(BrowserArgs):
    needle_inserted: Annotated[bool, Field(strict=True)]


class CalibrateProbeArgs(BrowserArgs):
    n_poses: Annotated[int, Field(strict=True)] | None = None
    speed_scale: BrowserFloat | None = None


class CalibrateNeedleArgs(BrowserArgs):
    sweep_deg: BrowserFloat | None = None
    step_deg: BrowserFloat | None = None


class ScanArgs(BrowserArgs):
    kind: Literal["rotary", "linear"] = "rotary"
    start: BrowserFloat | None = None
    stop: BrowserFloat | None = None
    step: BrowserFloat | None = None
    spacing_mm: BrowserFloat | None = None


class SceneArgs(BrowserArgs):
    scene: Literal["plane", "grid", "gelatin", "stylet"]


class TargetPlanArgs(BrowserArgs):
    axis: Literal["i", "j", "k"]
    u: Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
    v: Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
    """The click in the slice image, pixels."""


PlanId = Annotated[str, Field(max_length=64)]


class TargetGoArgs(BrowserArgs):
    plan_id: PlanId
    speed_scale: BrowserFloat | None = None


class TargetDiscardArgs(BrowserArgs):
    plan_id: PlanId = ""


BROWSER_COMMANDS: dict[str, type[BrowserArgs]] = {
    "stop": BrowserArgs,
    "enable": BrowserArgs,
    "disable": BrowserArgs,
    "home": BrowserArgs,
    "clear_fault": BrowserArgs,
    "take_control": BrowserArgs,
    "interlock": InterlockArgs,
    "calibrate_probe": CalibrateProbeArgs,
    "calibrate_needle": CalibrateNeedleArgs,
    "scan": ScanArgs,
    "cancel": BrowserArgs,
    "scene": SceneArgs,
    "target_plan": TargetPlanArgs,
    "target_go": TargetGoArgs,
    "target_discard": TargetDiscardArgs,
}


def check_args(name: str, args: dict[str, Any]) -> dict[str, Any]:
    """``args`` of command ``name`` validated; only the fields given and not null are kept
    (the command's defaults fill the rest). InvalidArgumentError names the field."""
    model = BROWSER_COMMANDS[name]
    try:
        parsed = model.model_validate(args)
    except ValidationError as exc:
        e = exc.errors(include_url=False)[0]
        field = ".".join(str(x) for x in e["loc"]) or "args"
        raise InvalidArgumentError(f"{name}: field '{field}': {e['msg']}",
                                   {"field": field}) from None
    return {k: v for k, v in parsed.model_dump(exclude_unset=True).items() if v is not None}
