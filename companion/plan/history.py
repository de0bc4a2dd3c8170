"""The plan JSON's SCvx history rows and their units."""

from __future__ import annotations

import math

from companion.scvx import solver as scvx

#: History keys in the solver's scaled units (dimensionless, not SI): the trust-region radius
#: bounds blocks of z that are each scaled by their own reference (positions by L, thrusts by
#: As, the time step by tau: companion.scvx.problems.trajectory), times the group's factor; the
#: virtual control, the defect (the worst row's violation) and the predicted decrease of the
#: merit sum or compare rows of different physical units (position and velocity defects, rod
#: lengths, clearances), each scaled to order one. No one SI conversion fits them: they are
#: written as SCvx saw them.
SCALED_HISTORY_KEYS = ("virtual_control", "trust_region", "predicted_decrease", "defect")


def history_units(free_time: bool) -> dict[str, str]:
    """The units of the plan JSON's history rows (the plan JSON's ``scvx.history_units``):
    cost in SI (minimum time: the flight time, s; minimum energy: the vehicles' mean |a| summed,
    m/s^2), rho a ratio, times in s, and SCALED_HISTORY_KEYS "scaled"."""
    units = {
        "cost": "s" if free_time else "m/s^2",
        "rho": "1",
        "solver_time_s": "s",
        "wall_time_s": "s",
    }
    return units | {key: "scaled" for key in SCALED_HISTORY_KEYS}


def history_entry(rec: scvx.IterationRecord, cost_scale: float) -> dict:
    """One row of the plan JSON's history; units as history_units says (cost in SI, seconds
    for minimum time; SCALED_HISTORY_KEYS in the solver's scaled units)."""

    def num(x: float | None) -> float | None:
        return None if x is None or not math.isfinite(x) else float(x)

    return {
        "iteration": rec.iteration,
        "cost": num(rec.cost * cost_scale),
        "virtual_control": num(rec.virtual_control),
        "trust_region": num(rec.trust_region),
        "accepted": rec.accepted,
        "rho": num(rec.rho),
        "predicted_decrease": num(rec.predicted_decrease),
        "defect": num(rec.defect),
        "solver_time_s": num(rec.solver_time_s),
        "wall_time_s": num(rec.wall_time_s),
        "status": rec.status,
    }
