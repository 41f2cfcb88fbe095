"""What a sweep says about robustness: the worst case and the fraction of cases that stay within
their torque bounds and within a tracking tolerance.

A case counts as within bounds when it completed (it did not leave its envelope or fail) and
every joint's torque stayed inside its bounds over the whole run; within the tolerance when it
completed and every joint's max ``|z1|`` over the window is at most the tolerance (default
:data:`TOLERANCE`). The worst case is the one with the largest max ``|z1|`` over the window, a
case that did not complete being worse than any that did.
"""

from __future__ import annotations

import math

#: The default tracking tolerance [rad] or [m] (the sweep file's ``tolerance``).
TOLERANCE = 2e-2


def _worst_error(row: dict) -> float:
    joints = row.get("joints") or []
    vals = [j.get("max_abs_z1") for j in joints]
    if row.get("status") != "ok" or not vals or any(v is None for v in vals):
        return math.inf
    return max(vals)


def summary(rows: list[dict], tolerance: float = TOLERANCE) -> dict:
    """robustness.json from the sweep's rows (``run_case``'s)."""
    n = len(rows)
    ok = [r for r in rows if r.get("status") == "ok"]
    bounded = [r for r in ok if r.get("within_bounds")]
    tight = [r for r in ok if _worst_error(r) <= tolerance]
    worst = max(rows, key=_worst_error) if rows else None
    out: dict = {
        "cases": n,
        "completed": len(ok),
        "fraction_within_bounds": len(bounded) / n if n else None,
        "fraction_within_tolerance": len(tight) / n if n else None,
        "tolerance": tolerance,
        "worst_case": None,
    }
    if worst is not None:
        err = _worst_error(worst)
        rms = [j["rms_z1"] for j in worst.get("joints") or [] if j.get("rms_z1") is not None]
        out["worst_case"] = {
            "id": worst["id"],
            "params": worst["params"],
            "status": worst["status"],
            "error": worst.get("error", ""),
            "max_abs_z1": err if math.isfinite(err) else None,
            "worst_rms_z1": max(rms) if rms else None,
        }
    return out


def line(s: dict) -> str:
    """One line for the terminal."""
    w = s["worst_case"] or {}
    worst = f"{w['max_abs_z1']:.3g}" if w.get("max_abs_z1") is not None else f"{w.get('status')} ({w.get('error')})"
    frac_b, frac_t = s["fraction_within_bounds"], s["fraction_within_tolerance"]
    return (
        f"robustness: {frac_b:.0%} of the cases within their torque bounds, {frac_t:.0%} within "
        f"max |z1| <= {s['tolerance']:g}; worst case {w.get('id')} {w.get('params')}: max |z1| {worst}"
        if s["cases"]
        else "robustness: no case"
    )
