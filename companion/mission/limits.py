"""The limits on a mission: the ONE place. docs/mission_format.md ("Limits") gives each with its
reason.

Resource limits keep `companion plan` (and the daemon, which plans on arrival) within about
2 GiB of memory and minutes of time for ANY file that validates. What dominates memory is the
SCvx subproblem of a coupled group of vehicles. The planner's default path (the direct Clarabel
backend, companion/scvx/convex/direct.py) holds its constraint matrix and Clarabel's KKT
factorisation: measured at ~500 bytes per nonzero, linear in nodes x vehicles and in obstacles
x nodes x vehicles (:func:`direct_subproblem_estimate`). The cvxpy reference path
(COMPANION_SCVX_BACKEND=cvxpy) canonicalises a DPP problem at up to ~33 bytes x variables x
parameters, quadratic in them and over 10x the whole process's peak of the direct path at
the same mission (:func:`cvxpy_subproblem_estimate`). The single counts below are sanity bounds
with clear messages; MAX_SUBPROBLEM_BYTES bounds their combination (see
:func:`subproblem_estimate`).

Physical ranges bound every number that reaches the planner. This module holds the numbers
and the estimates they are compared with; the checks that use them are in
:mod:`companion.mission.schema` (one value) and :mod:`companion.mission.resources` (several).
It imports nothing from the rest of the loader.
"""

from __future__ import annotations

import os

from companion.scvx.settings import BACKEND_VARIABLE, SUBPROBLEM_CACHE_SIZE

#: Bytes. Real missions are 1-5 KiB and the largest these limits allow ~20 KiB; PyYAML composes
#: 0.13-0.3 MiB/s on a slow 2-core machine, so this bounds validation to about 2 s (measured: a
#: 256 KiB file of keys or aliases). Checked on the file's size before it is read, so a huge
#: file is refused at once.
MAX_FILE_BYTES = 256 * 1024
#: Problems reported per file: a hostile file cannot make the report (or the time) unbounded.
MAX_PROBLEMS = 100
#: Characters in the mission name and vehicle names (they go into 50-character STATUSTEXTs).
MAX_NAME_CHARS = 64
#: Discretisation nodes. The repo's missions use 20-80. One vehicle at 400 nodes: 25 MiB above
#: the imports through the direct path, 1.4 GiB through cvxpy (measured).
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
#: Estimated bytes of the convex subproblems planning holds (subproblem_estimate): the largest
#: coupled group's, and the sum over the groups the planner keeps built at once (below).
MAX_SUBPROBLEM_BYTES = 1536 * 1024**2
#: The planner keeps this many built subproblems (one per distinct group shape): a mission's
#: coupled groups of different shapes hold their subproblems together (measured: a 4-vehicle
#: and a 3-vehicle rod chain at 400 nodes around 64 obstacles, 812 MiB alone, 1250 MiB
#: together). BACKEND_VARIABLE selects the planner's convex backend. Both from scvx.settings.
PLANNER_CACHED_SUBPROBLEMS = SUBPROBLEM_CACHE_SIZE
#: SCvx iterations: the planner may resume SCvx up to 10 more times (lambda escalations and dense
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


#: The direct path's memory model (direct_subproblem_estimate): bytes per nonzero of the
#: constraint matrix (counted by direct_subproblem_nonzeros) and a fixed part per group.
DIRECT_BYTES_PER_NONZERO = 600
DIRECT_FIXED_BYTES = 16 * 1024**2


def planner_backend() -> str:
    """The convex backend the planner runs: "cvxpy" when BACKEND_VARIABLE says so, else the
    default "direct" (the planner reads the variable at import; the loader at each check)."""
    return "cvxpy" if os.environ.get(BACKEND_VARIABLE, "direct") == "cvxpy" else "direct"


def direct_subproblem_nonzeros(vehicles: int, rods: int, pairs: int, obstacles: int, nodes: int) -> int:
    """An upper bound on the nonzeros of the direct backend's constraint matrix for one coupled
    group (companion/scvx/convex/direct.py, "mirror" formulation, the default).

    Counted exactly from the built matrix over 126 small groups of every kind (1-5 vehicles, 5-17
    nodes, 0-4 rods, separation or not, 0-3 obstacles; no residual), for the costliest options
    a mission can choose: a free final time (fixed-time dynamics are linear: 32 fewer per
    vehicle and node), a tilt bound on every vehicle (+5), a slope bound on every rod (+4 per
    rod and node) and the 1-norm trust region (+9, or +27 with the state trust region; the
    2-norm 1-3 fewer). Per vehicle and node 87 (dynamics and their virtual control, speed and thrust
    cones, the thrust trust region), and 30 more when rods, separation or obstacles couple or
    bend the paths (the state trust region); per rod and node 57 (15 for its length rows, 42 for
    the two rows of its mid-interval length band, couplings.RodMidLength, 19 entries each with
    their virtual control, which the planner builds where a rod needs it); per separation pair and node
    8; per obstacle, vehicle and node 10 (a node keep-out row, 2 entries, and a chord keep-out
    row, 4 entries, each with its virtual control; chord rows exist where the nodes are coarse
    beside the keep-out radius, counted always); per obstacle, rod and node 6. The negative
    per-vehicle and per-group terms of the exact count are left out."""
    kn = vehicles * nodes
    coupled = 30 if (rods or pairs or obstacles) else 0
    return (
        (87 + coupled) * kn
        + 57 * rods * nodes
        + 8 * pairs * nodes
        + 10 * obstacles * kn
        + 6 * obstacles * rods * nodes
    )


def direct_subproblem_estimate(
    vehicles: int, rods: int, pairs: int, obstacles: int, nodes: int
) -> tuple[int, float]:
    """(nonzeros, bytes) of one coupled group's subproblem on the direct Clarabel path, the
    planner's default: the sparse data, Clarabel's solver (KKT matrix, its LDL factorisation
    with fill-in, the iterates) and the per-solve lists handed to it.

    Measured: peak RSS of building it and solving it in SCvx steps (or whole plans), minus the
    126 MiB of a process that only imports companion, numpy, scipy, clarabel and cvxpy; Clarabel
    0.11, 2 cores. Nonzeros as counted by :func:`direct_subproblem_nonzeros`:

    ========================================================  =========  ==========  =========
    group (vehicles, rods, separation pairs, obstacles, nodes) nonzeros   measured    estimate
    ========================================================  =========  ==========  =========
    1 vehicle, 400 nodes (whole plan, with its exact start)        35 k      25 MiB     36 MiB
    1 vehicle, 100 nodes, 64 obstacles (whole plan)                76 k      20 MiB     59 MiB
    1 vehicle, 400 nodes, 64 obstacles, chords (whole plan)       303 k     152 MiB    189 MiB
    8 vehicles, 28 pairs, 40 nodes (whole plan)                    46 k      22 MiB     43 MiB
    8 vehicles, 28 pairs, 80 nodes (whole plan)                    93 k      46 MiB     69 MiB
    16 vehicles, 120 pairs, 16 nodes (whole plan)                  45 k      25 MiB     42 MiB
    16 vehicles, 120 pairs, 16 nodes, 64 obstacles                209 k     103 MiB    136 MiB
    5 vehicles, 10 pairs, 400 nodes                               266 k     117 MiB    168 MiB
    5 vehicles, 10 pairs, 400 nodes, 64 obstacles                1546 k     757 MiB    901 MiB
    16 vehicles, 15 rods, 400 nodes                               839 k     388 MiB    496 MiB
    64 vehicles, 63 rods, 100 nodes                               843 k    ~413 MiB    499 MiB
    2 vehicles, 1 rod, 400 nodes, 64 obstacles                    765 k     369 MiB    454 MiB
    4 vehicles, 3 rods, 400 nodes, 64 obstacles                  1690 k     812 MiB    983 MiB
    8 vehicles, 7 rods, 400 nodes, 64 obstacles                  3540 k    1711 MiB   2041 MiB
    (the same with tilt, slope and the 1-norm trust region)      3540 k    1752 MiB   2041 MiB
    64 vehicles, 63 rods, 100 nodes, 32 obstacles                4101 k   ~2069 MiB   2363 MiB
    16 vehicles, 15 rods, 400 nodes, 64 obstacles                7239 k    3416 MiB   4158 MiB
    ========================================================  =========  ==========  =========

    (~: Clarabel capped at 2 interior-point iterations, +10 % as measured where both were run.
    The rows with rods were measured before the rods' mid-interval bands, 42 nonzeros per rod
    and node more, which the estimate counts.)
    Memory is linear in the nonzeros: 460-530 bytes per counted nonzero from 0.2 M to 7 M of
    them, whatever couples the group; the model's 600 bytes and fixed 16 MiB are above every
    measured point. The fixed-time and smaller trust-region options have fewer nonzeros than
    counted and measured no more per nonzero (4 vehicles, 3 rods, 400 nodes, 64 obstacles: 791
    MiB with a fixed final time). A plan's own records (iterates, trajectories, the dense
    verification) are not in it: 97 MiB for 64 uncoupled vehicles at 100 nodes, whose 64
    subproblems of 21 MiB share one built subproblem."""
    nonzeros = direct_subproblem_nonzeros(vehicles, rods, pairs, obstacles, nodes)
    return nonzeros, DIRECT_FIXED_BYTES + DIRECT_BYTES_PER_NONZERO * nonzeros


#: Bytes of cvxpy's canonicalisation per variable x parameter (cvxpy_subproblem_estimate).
CVXPY_BYTES_PER_PRODUCT = 33.0


def cvxpy_subproblem_estimate(
    vehicles: int, rods: int, pairs: int, obstacles: int, nodes: int, free_time: bool
) -> tuple[int, int, float]:
    """(variables, parameters, bytes) of one coupled group's convex subproblem as cvxpy
    canonicalises it (DPP: every Jacobian entry, datum and reference value is a Parameter): the
    reference path, COMPANION_SCVX_BACKEND=cvxpy.

    Calibrated on this planner: per vehicle and node ~23 cvxpy variables (state, thrust,
    virtual control, slacks) and ~17 parameters; per rod or separation pair and node 1
    variable (its virtual control) and 7 parameters (6 Jacobian entries and a value), and per
    rod and node 2 more variables and 40 more parameters (its mid-interval length band: two rows
    of 19 Jacobian entries and a value, couplings.RodMidLength); per
    obstacle, vehicle and node 2 rows (node keep-out and chord keep-out) with 2 variables and 8
    parameters; per obstacle, rod and node 1 and 5; and when anything couples or bends the
    paths (rods, separation, obstacles) the state trust region adds ~6 parameters per vehicle
    and node (the reference position and velocity); the proximal term (ScvxSettings.proximal_weight)
    adds a variable and a parameter per trust-region variable (3 per vehicle and node, the thrust,
    or 9 with the state trust region, and the time step). Peak memory of the canonicalisation was
    measured at 9-32 bytes x variables x parameters for a free final time (the most with tilt
    bounds, which tools/bench_solver.py's swaps have); the model's 33 is above every point.
    Fixed-time missions have fewer of both but cost up to ~K/5 times more per pair (one cvxpy
    constraint per vehicle for the fixed-time dynamics). Measured above the imports (build and one
    subproblem solve, cvxpy 1.7, with the proximal term): 8 vehicles with separation at 30 nodes
    2536 MiB (estimate 3637), with tilt bounds (bench_solver's swap) 3538 MiB; 8 at 20 nodes 1104
    MiB (1617); 4 with separation at 40 nodes 823 MiB (1148); 1 vehicle at 400 nodes 1913 MiB
    (2619); 2 vehicles, a rod and 16 obstacles at 40 nodes 2061 MiB (2973); 1 vehicle and 16
    obstacles at 100 nodes 868 MiB (3224). tests/test_mission_limits.py
    checks the counts against cvxpy's, so a change to the planner that breaks the calibration
    shows up there."""
    kn = vehicles * nodes
    coupling = (rods + pairs) * nodes
    around, rod_around = obstacles * kn, obstacles * rods * nodes
    state_trust = 6 * kn if (rods or pairs or obstacles) else 0
    proximal = 3 * kn + state_trust + 1
    band = rods * nodes
    variables = 23 * kn + coupling + 2 * band + 2 * around + rod_around + proximal
    parameters = 17 * kn + 7 * coupling + 40 * band + 8 * around + 5 * rod_around + state_trust + proximal + 1
    factor = 1.0 if free_time else max(1.0, vehicles / 5)
    return variables, parameters, CVXPY_BYTES_PER_PRODUCT * variables * parameters * factor


def subproblem_estimate(
    vehicles: int,
    rods: int,
    pairs: int,
    obstacles: int,
    nodes: int,
    free_time: bool,
    backend: str | None = None,
) -> float:
    """Estimated bytes of one coupled group's convex subproblem on ``backend`` ("direct" or
    "cvxpy"; default: :func:`planner_backend`), the figure compared with MAX_SUBPROBLEM_BYTES."""
    if (backend or planner_backend()) == "cvxpy":
        return cvxpy_subproblem_estimate(vehicles, rods, pairs, obstacles, nodes, free_time)[2]
    return direct_subproblem_estimate(vehicles, rods, pairs, obstacles, nodes)[1]


def dense_samples(vehicles: int, horizon: float, nodes: int, plans: int) -> float:
    """Vehicles x samples the dense verification evaluates (compared with MAX_DENSE_SAMPLES):
    ``horizon`` seconds at DENSE_RATE_HZ, plus DENSE_SAMPLES_PER_INTERVAL + 1 points in every
    interval of each of ``plans`` plans (one per coupled group) of ``nodes`` nodes."""
    return vehicles * (DENSE_RATE_HZ * horizon + (DENSE_SAMPLES_PER_INTERVAL + 1) * nodes * plans)
