"""Versioned calibration store: every result a new file, written atomically; never overwritten.

Layout under ``storage_dir``::

    calibrations/<kind>/<id>.json     one result each: {"id", "kind", "created", "provenance",
                                      "result": {...}}; id = <UTC time>-<8 hex>
    calibrations/active.json          {"<kind>": "<id>", ...}: what scans and targeting use

Writes go to a temporary file in the same directory, are fsynced, then renamed into place
(and the directory fsynced), so a crash leaves either the old or the new file, never half.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import tempfile
import time
from pathlib import Path
from typing import Any

from drivers.atomic import fsync_dir
from protocol.errors import InvalidArgumentError, NotFoundError

KINDS = ("probe", "needle", "handeye")


def atomic_write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=1, sort_keys=True)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent, strict=True)


def _check_kind(kind: str) -> str:
    if kind not in KINDS:
        raise InvalidArgumentError(
            f"calibration kind {kind!r} is not one of {', '.join(KINDS)}", {"field": "kind"}
        )
    return kind


class CalibrationStore:
    def __init__(self, root: Path) -> None:
        self.root = root / "calibrations"

    def save(
        self, kind: str, result: dict[str, Any], provenance: dict[str, Any], activate: bool = True
    ) -> str:
        """Store a new calibration (never overwriting one) and make it active."""
        _check_kind(kind)
        cal_id = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-" + secrets.token_hex(4)
        path = self.root / kind / f"{cal_id}.json"
        if path.exists():  # pragma: no cover - 32 random bits within one second
            raise FileExistsError(path)
        atomic_write_json(
            path,
            {
                "id": cal_id,
                "kind": kind,
                "created": time.time(),
                "provenance": provenance,
                "result": result,
            },
        )
        if activate:
            self.use(kind, cal_id)
        return cal_id

    def list(self, kind: str | None = None) -> list[dict[str, Any]]:
        kinds = [_check_kind(kind)] if kind else list(KINDS)
        active = self.active_ids()
        out = []
        for k in kinds:
            for p in sorted((self.root / k).glob("*.json")):
                doc = json.loads(p.read_text())
                gates = (doc.get("provenance") or {}).get("gates") or {}
                out.append(
                    {
                        "id": doc["id"],
                        "kind": k,
                        "created": doc["created"],
                        "active": active.get(k) == doc["id"],
                        "summary": _summary(k, doc["result"]),
                        "in_bounds": gates.get("passed"),  # None: no gate record
                    }
                )
        return out

    def load(self, kind: str, cal_id: str | None = None) -> dict[str, Any]:
        """A stored calibration, or the active one of ``kind`` when ``cal_id`` is None."""
        _check_kind(kind)
        if cal_id is None:
            cal_id = self.active_ids().get(kind)
            if cal_id is None:
                raise NotFoundError(
                    f"no active {kind} calibration; run `trusbot calibrate {kind}`", {"kind": kind}
                )
        if "/" in cal_id or cal_id.startswith("."):
            raise InvalidArgumentError(f"calibration id {cal_id!r} is not valid", {"field": "id"})
        path = self.root / kind / f"{cal_id}.json"
        if not path.exists():
            raise NotFoundError(f"no {kind} calibration {cal_id!r}", {"id": cal_id})
        doc: dict[str, Any] = json.loads(path.read_text())
        return doc

    def active_ids(self) -> dict[str, str]:
        path = self.root / "active.json"
        if not path.exists():
            return {}
        data: dict[str, str] = json.loads(path.read_text())
        return data

    def use(self, kind: str, cal_id: str) -> None:
        self.load(kind, cal_id)  # must exist
        active = self.active_ids()
        active[kind] = cal_id
        atomic_write_json(self.root / "active.json", active)


def _summary(kind: str, result: dict[str, Any]) -> str:
    if kind == "probe":
        rms = result.get("residual_rms_mm")
        obs = result.get("observability", {}).get("observable")
        return f"residual {rms:.3f} mm, observable {obs}" if rms is not None else ""
    return ", ".join(f"{k}={v}" for k, v in result.items() if isinstance(v, int | float))[:80]
