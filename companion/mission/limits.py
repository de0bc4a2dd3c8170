"""The limits on a mission: the ONE place. docs/mission_format.md ("Limits") gives each with its
reason.

Resource limits keep `companion plan` (and the daemon, which plans on arrival) within about
2 GiB of memory and minutes of time for ANY file that validates. What dominates memory is
cvxpy's canonicalisation of the SCvx subproblem of the largest coupled group of vehicles:
measured on this planner (cvxpy 1.x, Clarabel) at ~25 bytes x variables x parameters, i.e.
quadratic in nodes x vehicles, and worse with separation pairs and obstacles. The single
counts below are sanity bounds with clear messages; MAX_SUBPROBLEM_BYTES bounds their
combination (see :func:`subproblem_estimate`).

Physical ranges bound every number that reaches the planner. This module holds the numbers
and the estimates they are compared with; the checks that use them are in
:mod:`companion.mission.schema` (one value) and :mod:`companion.mission.resources` (several).
It imports nothing from the rest of the loader.
"""

from __future__ import annotations

#: Bytes. Real missions are 1-5 KiB and the largest these limits allow ~20 KiB; PyYAML composes
#: 0.13-0.3 MiB/s on a slow 2-core machine, so this bounds validation to about 2 s (measured: a
#: 256 KiB file of keys or aliases). Checked on the file's size before it is read, so a huge
#: file is refused at once.
MAX_FILE_BYTES = 256 * 1024
#: Problems reported per file: a hostile file cannot make the report (or the time) unbounded.
MAX_PROBLEMS = 100
#: Characters in the mission name and vehicle names (they go into 50-character STATUSTEXTs).
MAX_NAME_CHARS = 64
#: Discretisation nodes. The repo's missions use 20-80; one vehicle at 400 nodes is ~1.5 GiB.
MAX_NODES = 400
#: Vehicles in one mission: the daemon streams 50 Hz setpoints to each one.
MAX_VEHICLES = 64
#: Rods (links) and obstacles per mission: every one adds constraints at every node.
MAX_LINKS = 64
MAX_OBSTACLES = 64
#: Vehicles x nodes over the mission: plan size and total planning time (each coupled group is
#: one SCvx problem; uncoupled vehicles are planned one after another).
MAX_VEHICLE_NODES = 6400
#: Separation pairs x nodes: separation couples EVERY pair of vehicles not joined by a rod
#: (vehicles^2 / 2 pairs), one non-convex constraint per pair per node.
MAX_SEPARATION_PAIR_NODES = 4000
#: Estimated bytes to canonicalise the largest coupled group's subproblem (subproblem_estimate).
MAX_SUBPROBLEM_BYTES = 1536 * 1024**2
#: SCvx iterations: the planner may resume SCvx up to 6 more times (lambda escalations and dense
#: refinement rounds), so this caps planning at a few thousand subproblem solves.
MAX_ITERATIONS = 200
#: Seconds: a fixed final time, a time guess, and the least flight time of a free-time mission.
#: Longer than any quadcopter battery; bounds the dense verification below.
MAX_FLIGHT_TIME_S = 3600.0
MIN_FLIGHT_TIME_S = 0.01  # a time scale below this underflows the planner's scaling
#: The dense verification samples every plan at the setpoint rate plus a few points in every
#: interval of every plan, and evaluates each vehicle there. Defined here, where `validate`
#: bounds its cost; plan/verify.py and plan/planner.py import them.
DENSE_RATE_HZ = 50.0
DENSE_SAMPLES_PER_INTERVAL = 8
#: Vehicles x dense samples: a one-hour flight of 22 vehicles; ~0.5 GiB at the verifier's
#: ~100 bytes per vehicle and sample, and the verifier's time is linear in it.
MAX_DENSE_SAMPLES = 4_000_000

# Physical ranges: every number that reaches the planner is bounded, so float extremes (1e300,
# 1e-300) never do; the bounds are generous for quadcopters, and each has its reason in the docs.
#: Metres from the mission origin, for any position, obstacle centre or height. The mission frame
#: is a flat NED tangent plane: 10 km out the Earth has curved 7.8 m below it, and MAVLink's
#: float32 local positions still resolve 1 mm.
MAX_DISTANCE_M = 10_000.0
#: m/s: max_speed range; also the bound on any start or goal velocity.
MIN_SPEED_MPS, MAX_SPEED_MPS = 0.01, 100.0
#: m/s^2: specific thrust above g to hover, up to ~10 g (racing quadcopters reach 5-6 g).
MAX_THRUST_ACCEL = 100.0
#: deg: a tilt bound below 1 deg leaves no horizontal thrust to speak of; 89 is no bound at all.
MIN_TILT_DEG, MAX_TILT_DEG = 1.0, 89.0
#: m: obstacle radius (a centimetre is below any tracking accuracy), rod length, separation.
MIN_RADIUS_M = 0.01
MIN_ROD_M, MAX_ROD_M = 0.1, 100.0
MIN_SEPARATION_M, MAX_SEPARATION_M = 0.01, 1000.0
#: m AMSL: below the Dead Sea shore (-430 m) to above Everest (8849 m).
MIN_ALT_M, MAX_ALT_M = -1000.0, 10_000.0
#: SCvx settings, in the planner's scaled units (order one): radii, tolerance, lambda, factors.
#: Far outside these the radius update or the penalty overflows or underflows the solver.
MIN_RADIUS_SCALED, MAX_RADIUS_SCALED = 1e-9, 1e3
MIN_TOLERANCE, MAX_TOLERANCE = 1e-12, 1.0
MIN_WEIGHT, MAX_WEIGHT = 1e-6, 1e8
MAX_RADIUS_FACTOR = 100.0

#: A rod's endpoints must be within ``REL * length + ABS`` metres of its length at start and goal.
ROD_LENGTH_TOLERANCE_REL = 1e-3
ROD_LENGTH_TOLERANCE_ABS = 1e-6


def subproblem_estimate(
    vehicles: int, rods: int, pairs: int, obstacles: int, nodes: int, free_time: bool
) -> tuple[int, int, float]:
    """(variables, parameters, bytes) of one coupled group's convex subproblem as cvxpy
    canonicalises it (DPP: every Jacobian entry, datum and reference value is a Parameter).

    Calibrated on this planner: per vehicle and node ~23 cvxpy variables (state, thrust,
    virtual control, slacks) and ~17 parameters; per rod or separation pair and node 1
    variable (its virtual control) and 7 parameters (6 Jacobian entries and a value); per
    obstacle, vehicle and node 2 rows (node keep-out and chord keep-out) with 2 variables and 8
    parameters; per obstacle, rod and node 1 and 5; and when anything couples or bends the
    paths (rods, separation, obstacles) the state trust region adds ~6 parameters per vehicle
    and node (the reference position and velocity). Peak memory of the canonicalisation was
    measured at 24-25 bytes x variables x parameters for a free final time; fixed-time missions
    have fewer of both but cost up to ~K/5 times more per pair (one cvxpy constraint per
    vehicle for the fixed-time dynamics). tests/test_mission_limits.py checks the counts against
    cvxpy's, so a change to the planner that breaks the calibration shows up there."""
    kn = vehicles * nodes
    coupling = (rods + pairs) * nodes
    around, rod_around = obstacles * kn, obstacles * rods * nodes
    variables = 23 * kn + coupling + 2 * around + rod_around
    state_trust = 6 * kn if (rods or pairs or obstacles) else 0
    parameters = 17 * kn + 7 * coupling + 8 * around + 5 * rod_around + state_trust
    factor = 1.0 if free_time else max(1.0, vehicles / 5)
    return variables, parameters, 25.0 * variables * parameters * factor


def dense_samples(vehicles: int, horizon: float, nodes: int, plans: int) -> float:
    """Vehicles x samples the dense verification evaluates (compared with MAX_DENSE_SAMPLES):
    ``horizon`` seconds at DENSE_RATE_HZ, plus DENSE_SAMPLES_PER_INTERVAL + 1 points in every
    interval of each of ``plans`` plans (one per coupled group) of ``nodes`` nodes."""
    return vehicles * (DENSE_RATE_HZ * horizon + (DENSE_SAMPLES_PER_INTERVAL + 1) * nodes * plans)
