"""Bench of the calibrations' quality gates (issue 22); prints ONE JSON object.

Run: ``uv run python bench/gates.py [--good N] [--bad M] [--only needle|probe|handeye]``.

Per calibration (needle guide, probe, hand-eye) the seeded cases of tests/gate_cases.py run
offline through the same steps as the guidance jobs (simulated frames, the same detectors,
solvers, gates and bounds of the embedded configurations): ``N`` seeds of the good case (the
right phantom, sound data), ``M`` seeds of each wrong scene (another phantom, or none, in the
tank) and of each corrupted observation set (bent guide bracket, a stylet cut to 17 mm, a
probe calibration turned 10° or slid 8 mm since, the gelatin pushed 3 mm along the needle
mid-scan; a homing error of 2°, frames paired with the previous pose, scale bars read 10 %
long, the rig slipping 4 mm half way, a loose coupling of 1° per pose; the fixed probe
knocked half way, false blobs, the scanner's depth not the one assumed). For each: refused or
accepted, and why; a bad case accepted is counted as wrongly accepted whatever its error, and
listed with its errors against the simulator's truth.

Figures per calibration and in total, next to the issue's goals: bad cases tried, refused,
wrongly accepted (goal 0), good cases tried, wrongly refused (goal 0); per case kind the
first reason; and the good cases' closest approach to a bound (the check whose value came
nearest its limit, as a fraction of the allowed range: 1.0 would be a refusal; the three
nearest checks), the margin left for real data.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from calib.gates import Check
from tests.gate_cases import CASES, Outcome


def closeness(c: Check) -> float | None:
    """How far into its allowed range a passing check's value is: 0 at the best end (or the
    middle of a two-sided window), 1 at the bound; errors, σ and deviations only (checks with
    an upper bound)."""
    v = float(c.value)
    if not math.isfinite(v) or c.unit == "(1 = yes)":  # a yes/no check has no margin
        return None
    if c.low is not None and c.high is not None:
        half = 0.5 * (c.high - c.low)
        return abs(v - 0.5 * (c.high + c.low)) / half if half > 0 else None
    if c.high is not None:
        return v / c.high if c.high > 0 else None
    return None  # lower bounds are counts and fractions: no "error" to approach them


def summarise(outcomes: list[Outcome], kinds: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for kind in ("good", "wrong_scene", "corrupted"):
        rows = [o for o in outcomes if kinds[o.case] == kind]
        if kind == "good":
            out[kind] = {"tried": len(rows), "wrongly_refused": sum(o.refused for o in rows),
                         "refused_cases": [f"{o.case}/{o.seed}: {o.reasons[0]}"
                                           for o in rows if o.refused]}
        else:
            acc = [o for o in rows if not o.refused]
            out[kind] = {"tried": len(rows), "refused": len(rows) - len(acc),
                         "wrongly_accepted": len(acc),
                         "accepted_cases": [{"case": o.case, "seed": o.seed, "errors": o.errors}
                                            for o in acc]}
    per_case: dict[str, Any] = {}
    for o in outcomes:
        e = per_case.setdefault(o.case, {"kind": kinds[o.case], "tried": 0, "refused": 0,
                                         "reason": None})
        e["tried"] += 1
        e["refused"] += int(o.refused)
        if o.refused and e["reason"] is None:
            e["reason"] = o.reasons[0] if o.reasons else ""
            if len(o.reasons) > 1:
                e["reason"] += f" (+{len(o.reasons) - 1} more)"
    out["cases"] = per_case
    nearest: dict[str, tuple[float, Check, str]] = {}
    for o in outcomes:
        if kinds[o.case] != "good" or o.report is None:
            continue
        for c in o.report.checks:
            f = closeness(c) if c.ok else None
            if f is not None and (c.name not in nearest or f > nearest[c.name][0]):
                nearest[c.name] = (f, c, f"{o.case}/{o.seed}")
    out["good_closest_to_a_bound"] = [
        {"check": c.name, "value": float(c.value), "bound": c.bound(),
         "fraction_of_range": round(f, 3), "case": where}
        for f, c, where in sorted(nearest.values(), key=lambda t: -t[0])[:3]]
    good = [o for o in outcomes if kinds[o.case] == "good"]
    if good:
        keys = sorted({k for o in good for k in o.errors})
        out["good_errors_vs_truth_max"] = {k: max(o.errors.get(k, 0.0) for o in good)
                                           for k in keys}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--good", type=int, default=5, help="seeds of each good case")
    ap.add_argument("--bad", type=int, default=2, help="seeds of each wrong scene / corruption")
    ap.add_argument("--only", choices=sorted(CASES), default=None)
    args = ap.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    result: dict[str, Any] = {"seeds": {"good": args.good, "bad": args.bad}, "calibrations": {}}
    totals = {"bad_tried": 0, "bad_refused": 0, "wrongly_accepted": 0, "good_tried": 0,
              "good_wrongly_refused": 0}
    for name, (fn, wrong, corrupt) in CASES.items():
        if args.only and name != args.only:
            continue
        t0 = time.monotonic()
        kinds = {"good": "good", **dict.fromkeys(wrong, "wrong_scene"),
                 **dict.fromkeys(corrupt, "corrupted")}
        outcomes = [fn("good", 100 + s) for s in range(args.good)]
        for case in (*wrong, *corrupt):
            outcomes += [fn(case, 200 + s) for s in range(args.bad)]
        summ = summarise(outcomes, kinds)
        summ["duration_s"] = round(time.monotonic() - t0, 1)
        result["calibrations"][name] = summ
        for kind in ("wrong_scene", "corrupted"):
            totals["bad_tried"] += summ[kind]["tried"]
            totals["bad_refused"] += summ[kind]["refused"]
            totals["wrongly_accepted"] += summ[kind]["wrongly_accepted"]
        totals["good_tried"] += summ["good"]["tried"]
        totals["good_wrongly_refused"] += summ["good"]["wrongly_refused"]
    result["totals"] = totals
    result["goals"] = {"wrongly_accepted": 0, "good_wrongly_refused": 0}
    result["met"] = (totals["wrongly_accepted"] == 0 and totals["good_wrongly_refused"] == 0)
    print(json.dumps(result, indent=1, ensure_ascii=False))


if __name__ == "__main__":
    main()
