"""The plan as JSON (DESIGN.md section 4): arrays per node, SI units, NED.

Per vehicle: ``t`` [s], ``position`` [m], ``velocity`` [m/s], ``thrust_accel`` (specific thrust
a, m/s^2; held constant over the interval ending at that node, index 0 repeats index 1) and
``accel_setpoint`` (kinematic acceleration a + g, what goes into SET_POSITION_TARGET_LOCAL_NED).

The SCvx history is the one exception to SI: ``scvx.history_units`` names each row key's unit
(companion.plan.planner.history_units): cost, rho and the times are SI; the trust-region
radius, virtual control, defect and predicted decrease are the solver's scaled units.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from companion.plan.planner import Plan, history_units


def _finite(x: Any) -> Any:
    """Floats for JSON; non-finite numbers become null (JSON has no NaN)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _rows(a: np.ndarray) -> list:
    return [[float(v) for v in row] for row in a]


def plan_to_dict(plan: Plan) -> dict:
    """The plan JSON's content (README, "Plan JSON")."""
    history = [dict(row, group=",".join(g.vehicles)) for g in plan.groups for row in g.history]
    return _finite(
        {
            "mission": plan.mission,
            "final_time": float(plan.final_time),
            "converged": plan.converged,
            "feasible": plan.feasible,
            "status": plan.status,
            "reasons": plan.reasons,
            "scvx": {
                "iterations": plan.iterations,
                "plan_time_s": float(plan.plan_time_s),
                "history_units": history_units(plan.free_time),
                "history": history,
                "groups": [
                    {
                        "vehicles": g.vehicles,
                        "converged": g.converged,
                        "reason": g.reason,
                        "iterations": g.iterations,
                        "plan_time_s": float(g.plan_time_s),
                    }
                    for g in plan.groups
                ],
            },
            "verification": {
                "feasible": plan.verification.feasible,
                "margins": {k: float(v) for k, v in plan.verification.margins.items()},
                "violations": plan.verification.violations,
            },
            "vehicles": {
                name: {
                    "t": [float(v) for v in tr.t],
                    "position": _rows(tr.position),
                    "velocity": _rows(tr.velocity),
                    "thrust_accel": _rows(tr.thrust_accel),
                    "accel_setpoint": _rows(tr.accel_setpoint),
                }
                for name, tr in plan.trajectories.items()
            },
        }
    )


def plan_to_json(plan: Plan) -> str:
    return json.dumps(plan_to_dict(plan), indent=1, allow_nan=False)
