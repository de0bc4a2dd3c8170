#!/usr/bin/env python3
"""Planner robustness sweep: seeded random missions, planned with the real planner, each result
classified and the plan independently re-checked.

    python tools/robustness.py                    # 200 missions, seed 0, every kind
    python tools/robustness.py --count 40 --seed 7 --kinds single,fleet -v

Missions are written as YAML text and read by the real loader (``parse_mission``), so only
missions the validator accepts are planned (a draft it rejects is redrawn and counted). Kinds:

* ``single``  one vehicle, random start and goal (legs from 1 mm to 50 m, log-uniform), random
  limits, mostly at rest at both ends, sometimes moving;
* ``pillars`` one vehicle and one to three cylinders between its start and goal;
* ``rod``     two vehicles carrying a rod around one pillar;
* ``fleet``   two to eight vehicles trading places on a circle, with a separation.
* ``swap``    the same with four to eight vehicles (not in the default mix; tools/bench.py's sweep).

Each result is one of

* ``feasible``       the planner says feasible and the independent re-check agrees;
* ``infeasible``     the planner says it converged but the plan is not feasible (reported);
* ``not_converged``  the planner says it did not converge (reported);
* ``SILENT``         the planner says feasible but the independent re-check fails;
* ``CRASH``          an exception.

The independent re-check uses only the plan's public API (``Plan.trajectories``,
``VehicleTrajectory.sample``) and the mission: it re-integrates the dynamics from the start
with the planned thrusts, samples every interval finely (at least 20 points per interval and
1 kHz), and checks speed, thrust, tilt, boundary states, obstacle clearance of vehicles and
rods, rod lengths and separation. Exit status 1 if any result is SILENT or CRASH.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.constants import GRAVITY  # noqa: E402
from companion.mission import MissionError, parse_mission  # noqa: E402
from companion.plan.planner import plan_mission  # noqa: E402

KINDS = ("single", "pillars", "rod", "fleet")
G = np.array([0.0, 0.0, GRAVITY])
ORIGIN = "{lat: 47.397742, lon: 8.545594, alt: 488.0}"
#: node counts: few, so that the cache of canonicalised subproblems is reused
NODES = {"single": 30, "pillars": 30, "rod": 30, "fleet": 20}


# --- mission generator ------------------------------------------------------------------------


def _vec(x: Sequence[float]) -> str:
    return "[" + ", ".join(f"{float(c):.6f}" for c in x) + "]"


def _limits(rng: np.random.Generator, speed=(2.0, 8.0), thrust=(11.0, 20.0), tilt_share=0.5) -> dict:
    out = {"max_speed": float(rng.uniform(*speed)), "max_thrust_accel": float(rng.uniform(*thrust))}
    if rng.random() < tilt_share:
        out["max_tilt_deg"] = float(rng.uniform(25.0, 45.0))
    return out


def _limits_yaml(lim: dict) -> str:
    return "{" + ", ".join(f"{k}: {v:.6f}" for k, v in lim.items()) + "}"


def _header(name: str, lim: dict, nodes: int) -> list[str]:
    return [
        f"name: {name}",
        f"origin: {ORIGIN}",
        "defaults:",
        f"  limits: {_limits_yaml(lim)}",
        f"planner: {{final_time: free, nodes: {nodes}}}",
    ]


def _vehicle(name: str, p0, pf, v0=(0, 0, 0), vf=(0, 0, 0)) -> list[str]:
    return [
        f"  - name: {name}",
        f"    start: {{position: {_vec(p0)}, velocity: {_vec(v0)}}}",
        f"    goal:  {{position: {_vec(pf)}, velocity: {_vec(vf)}}}",
    ]


def _heading(rng: np.random.Generator) -> np.ndarray:
    a = rng.uniform(0, 2 * np.pi)
    return np.array([np.cos(a), np.sin(a), 0.0])


def _random_velocity(rng: np.random.Generator, vmax: float) -> np.ndarray:
    d = rng.normal(size=3)
    return d / np.linalg.norm(d) * rng.uniform(0.1, 0.6) * vmax


def gen_single(rng: np.random.Generator, name: str) -> str:
    lim = _limits(rng)
    p0 = np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-10, -1)])
    leg = float(np.exp(rng.uniform(np.log(1e-3), np.log(50.0))))
    d = rng.normal(size=3)
    d[2] *= 0.3
    pf = p0 + d / np.linalg.norm(d) * leg
    v0 = vf = np.zeros(3)
    if rng.random() < 0.3:  # moving at one or both ends
        which = rng.integers(1, 4)
        if which & 1:
            v0 = _random_velocity(rng, lim["max_speed"])
        if which & 2:
            vf = _random_velocity(rng, lim["max_speed"])
    lines = _header(name, lim, NODES["single"]) + ["vehicles:"] + _vehicle("a", p0, pf, v0, vf)
    return "\n".join(lines) + "\n"


def gen_pillars(rng: np.random.Generator, name: str) -> str:
    lim = _limits(rng)
    z = rng.uniform(-8, -2)
    u = _heading(rng)
    left = np.array([-u[1], u[0], 0.0])
    dist = rng.uniform(8, 30)
    p0 = np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), z])
    pf = p0 + dist * u + np.array([0, 0, rng.uniform(-2, 2)])
    count = int(rng.integers(1, 4))
    pillars, fractions = [], np.sort(rng.uniform(0.25, 0.75, count))
    for t in fractions:
        radius, margin = rng.uniform(0.3, 2.0), rng.uniform(0.0, 0.5)
        c = p0 + t * (pf - p0) + left * rng.uniform(-1, 1) * radius
        keep = radius + margin
        # start and goal well clear; pillars apart by a passage or overlapping into one block
        if min(np.linalg.norm((p0 - c)[:2]), np.linalg.norm((pf - c)[:2])) < keep + 1.0:
            continue
        if any(1e-9 < np.linalg.norm((c - q)[:2]) - keep - qk < 1.5 for q, qk, _ in pillars):
            continue
        z_range = None
        if rng.random() < 0.3:  # a pillar from the ground (z = 0) up to a random height
            z_range = (-float(rng.uniform(1, 10)), 0.0)
        pillars.append((c, keep, (radius, margin, z_range)))
    lines = _header(name, lim, NODES["pillars"]) + ["vehicles:"] + _vehicle("a", p0, pf)
    if pillars:
        lines.append("obstacles:")
        for c, _, (radius, margin, z_range) in pillars:
            extra = "" if z_range is None else f", z_range: {_vec(z_range)}"
            lines.append(
                f"  - {{type: cylinder, center: {_vec(c[:2])}, radius: {radius:.6f}, margin: {margin:.6f}{extra}}}"
            )
    return "\n".join(lines) + "\n"


def gen_rod(rng: np.random.Generator, name: str) -> str:
    lim = _limits(rng, speed=(2.0, 5.0), thrust=(12.0, 18.0))
    length = rng.uniform(1.0, 3.0)
    z = rng.uniform(-8, -2)
    u = _heading(rng)
    left = np.array([-u[1], u[0], 0.0])
    dist = rng.uniform(10, 25)
    c0 = np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), z])
    cf = c0 + dist * u
    radius, margin = rng.uniform(0.5, 1.5), rng.uniform(0.0, 0.4)
    centre = c0 + 0.5 * dist * u + left * rng.uniform(-0.5, 0.5) * radius
    # the rod across the direction of travel at the start; at the goal across or turned
    turn = rng.uniform(-np.pi / 2, np.pi / 2) if rng.random() < 0.3 else 0.0
    off0 = left * length / 2
    offf = (np.cos(turn) * left + np.sin(turn) * u) * length / 2
    slope = None if rng.random() < 0.5 else float(rng.uniform(10, 30))
    lines = _header(name, lim, NODES["rod"]) + ["vehicles:"]
    lines += _vehicle("a", c0 + off0, cf + offf) + _vehicle("b", c0 - off0, cf - offf)
    extra = "" if slope is None else f", max_slope_deg: {slope:.6f}"
    lines += [
        "links:",
        f"  - {{between: [a, b], length: {length:.6f}{extra}}}",
        "obstacles:",
        f"  - {{type: cylinder, center: {_vec(centre[:2])}, radius: {radius:.6f}, margin: {margin:.6f}}}",
    ]
    if rng.random() < 0.5:
        lines.append("separation: 1.0")
    return "\n".join(lines) + "\n"


def gen_fleet(rng: np.random.Generator, name: str, sizes: tuple = (2, 8)) -> str:
    """``sizes``: the fewest and the most vehicles (inclusive)."""
    lim = _limits(rng, speed=(2.0, 5.0), thrust=(12.0, 18.0))
    n = int(rng.integers(sizes[0], sizes[1] + 1))
    sep = float(rng.uniform(0.8, 1.5))
    radius = max(3.0, (sep + 1.5) / (2 * np.sin(np.pi / n)))
    angles = (
        2 * np.pi * np.arange(n) / n + rng.uniform(0, 2 * np.pi) + rng.uniform(-0.1, 0.1, n) * (2 * np.pi / n)
    )
    z = rng.uniform(-8, -3)
    ring = np.stack([radius * np.cos(angles), radius * np.sin(angles), z + rng.uniform(-0.3, 0.3, n)], axis=1)
    if rng.random() < 0.5 or n == 2:
        goals = -ring.copy()  # antipodes: everyone through the centre
        goals[:, 2] = ring[:, 2]
    else:
        perm = np.arange(n)
        while np.any(perm == np.arange(n)):  # a derangement: every vehicle moves
            perm = rng.permutation(n)
        goals = ring[perm]
    lines = _header(name, lim, NODES["fleet"]) + ["vehicles:"]
    for k in range(n):
        lines += _vehicle(f"v{k}", ring[k], goals[k])
    lines.append(f"separation: {sep:.6f}")
    return "\n".join(lines) + "\n"


def gen_swap(rng: np.random.Generator, name: str) -> str:
    """Four to eight vehicles trading places on a circle, with a separation (tools/bench.py's
    sweep; not one of the default kinds)."""
    return gen_fleet(rng, name, sizes=(4, 8))


GENERATORS = {
    "single": gen_single,
    "pillars": gen_pillars,
    "rod": gen_rod,
    "fleet": gen_fleet,
    "swap": gen_swap,
}


@dataclass
class Draft:
    kind: str
    name: str
    text: str
    mission: object
    rejected_drafts: int = 0


def generate(count: int, seed: int, kinds: Sequence[str] = KINDS, max_redraws: int = 50) -> list[Draft]:
    """``count`` missions, kinds in turn, each accepted by the real loader. Deterministic in
    ``seed``; a draft the validator rejects is redrawn (at most ``max_redraws`` times)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        kind = kinds[i % len(kinds)]
        name = f"{kind}_{i:03d}"
        for attempt in range(max_redraws + 1):
            text = GENERATORS[kind](rng, name)
            try:
                out.append(Draft(kind, name, text, parse_mission(text, f"<{name}>"), attempt))
                break
            except MissionError as exc:
                if attempt == max_redraws:
                    raise RuntimeError(
                        f"generator: {name}: {max_redraws} drafts rejected; last: {exc}"
                    ) from exc
    return out


# --- independent re-check -------------------------------------------------------------------


@dataclass(frozen=True)
class RecheckTolerances:
    boundary: float = 1e-6  # m, m/s: start and goal states
    integration: float = 1e-5  # m, m/s: re-integrated nodes vs the plan
    limit_rel: float = 1e-6  # speed, thrust, tilt
    clearance: float = 1e-6  # m, obstacles and separation, on the fine sampling
    rod_dense_rel: float = 1e-2  # rod length between nodes (chords, not arcs)
    rate_hz: float = 1000.0
    per_interval: int = 20


def _fine_times(t_nodes: np.ndarray, horizon: float, tol: RecheckTolerances) -> np.ndarray:
    pieces = [np.linspace(a, b, tol.per_interval + 1) for a, b in zip(t_nodes[:-1], t_nodes[1:])]
    grid = np.arange(0.0, horizon, 1.0 / tol.rate_hz)
    return np.unique(np.concatenate([grid, [horizon], t_nodes, *pieces]))


def _seg_point_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    t = np.clip(np.einsum("ij,ij->i", c - a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * d - c, axis=1)


def recheck(mission, plan, tol: RecheckTolerances = RecheckTolerances()) -> list[str]:
    """Problems an independent dense re-check finds in a plan (empty: it is sound)."""
    problems: list[str] = []
    tracks = plan.trajectories
    horizon = max(tr.t[-1] for tr in tracks.values())
    for v in mission.vehicles:
        tr = tracks[v.name]
        t, a = np.asarray(tr.t, float), np.asarray(tr.thrust_accel, float)
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(a)) and np.all(np.isfinite(tr.position))):
            problems.append(f"{v.name}: non-finite values")
            continue
        if t[0] != 0.0 or np.any(np.diff(t) < 0):
            problems.append(f"{v.name}: time grid does not start at 0 or runs backwards")
        # a zero-time plan is right only when the start state already is the goal state
        moving = not (
            np.allclose(v.start.position, v.goal.position, rtol=0.0, atol=1e-9)
            and np.array_equal(v.start.velocity, v.goal.velocity)
        )
        if moving and t[-1] <= 0.0:
            problems.append(f"{v.name}: zero-time plan for a vehicle that must move")
        # re-integrate p'' = a + g exactly, from the mission's start, with the planned thrusts
        p, vel = np.array(v.start.position, float), np.array(v.start.velocity, float)
        worst = 0.0
        for i in range(1, t.size):
            dt = t[i] - t[i - 1]
            acc = a[i] + G
            p, vel = p + vel * dt + acc * dt * dt / 2, vel + acc * dt
            worst = max(
                worst, float(np.abs(p - tr.position[i]).max()), float(np.abs(vel - tr.velocity[i]).max())
            )
        if worst > tol.integration:
            problems.append(f"{v.name}: re-integrated thrusts miss the planned states by {worst:.3e}")
        end_err = max(float(np.abs(p - v.goal.position).max()), float(np.abs(vel - v.goal.velocity).max()))
        if end_err > tol.integration:
            problems.append(f"{v.name}: re-integrated flight ends {end_err:.3e} from the goal state")
        s0, sf = tr.sample([0.0]), tr.sample([t[-1]])
        bc = max(
            float(np.abs(s0.position[0] - v.start.position).max()),
            float(np.abs(s0.velocity[0] - v.start.velocity).max()),
            float(np.abs(sf.position[0] - v.goal.position).max()),
            float(np.abs(sf.velocity[0] - v.goal.velocity).max()),
        )
        if bc > tol.boundary:
            problems.append(f"{v.name}: boundary states off by {bc:.3e}")
        s = tr.sample(_fine_times(t, t[-1], tol))
        lim = v.limits
        speed = float(np.linalg.norm(s.velocity, axis=1).max())
        if speed > lim.max_speed * (1 + tol.limit_rel):
            problems.append(f"{v.name}: speed {speed:.6f} > {lim.max_speed:g}")
        thrust = float(np.linalg.norm(s.thrust_accel, axis=1).max())
        if thrust > lim.max_thrust_accel * (1 + tol.limit_rel):
            problems.append(f"{v.name}: thrust {thrust:.6f} > {lim.max_thrust_accel:g}")
        if lim.max_tilt_deg is not None:
            tilt = float(
                np.degrees(
                    np.arctan2(np.linalg.norm(s.thrust_accel[:, :2], axis=1), -s.thrust_accel[:, 2])
                ).max()
            )
            if tilt > lim.max_tilt_deg * (1 + tol.limit_rel):
                problems.append(f"{v.name}: tilt {tilt:.4f} deg > {lim.max_tilt_deg:g}")
    # couplings on one fine common grid
    all_nodes = np.unique(np.concatenate([np.asarray(tr.t, float) for tr in tracks.values()]))
    times = _fine_times(all_nodes, horizon, tol)
    pos = {name: tr.sample(times).position for name, tr in tracks.items()}
    for j, ob in enumerate(mission.obstacles):
        c = np.array(ob.center, float)
        for name, p in pos.items():
            inside = (
                np.ones(len(p), bool)
                if ob.z_range is None
                else (p[:, 2] >= ob.z_range[0]) & (p[:, 2] <= ob.z_range[1])
            )
            if inside.any():
                gap = float((np.linalg.norm(p[inside, :2] - c, axis=1) - ob.keep_out).min())
                if gap < -tol.clearance:
                    problems.append(f"{name} inside obstacle {j} keep-out by {-gap:.3e} m")
        for link in mission.links:
            pa, pb = pos[link.between[0]], pos[link.between[1]]
            if ob.z_range is not None:  # the part of each rod inside the height band, sampled
                lam = np.linspace(0.0, 1.0, 41)
                pts = pa[:, None, :] + lam[None, :, None] * (pb - pa)[:, None, :]
                band = (pts[..., 2] >= ob.z_range[0]) & (pts[..., 2] <= ob.z_range[1])
                if band.any():
                    gap = float((np.linalg.norm(pts[band][:, :2] - c, axis=1) - ob.keep_out).min())
                    if gap < -tol.clearance:
                        problems.append(f"rod {link.between} inside obstacle {j} keep-out by {-gap:.3e} m")
                continue
            gap = float((_seg_point_distance(pa[:, :2], pb[:, :2], c) - ob.keep_out).min())
            if gap < -tol.clearance:
                problems.append(f"rod {link.between} inside obstacle {j} keep-out by {-gap:.3e} m")
    for link in mission.links:
        pa, pb = pos[link.between[0]], pos[link.between[1]]
        err = float(np.abs(np.linalg.norm(pa - pb, axis=1) - link.length).max())
        if err > tol.rod_dense_rel * link.length:
            problems.append(f"rod {link.between} length off by {err:.4f} m")
    if mission.separation is not None:
        linked = {frozenset(link.between) for link in mission.links}
        names = [v.name for v in mission.vehicles]
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                if frozenset((a, b)) in linked:
                    continue
                gap = float((np.linalg.norm(pos[a] - pos[b], axis=1) - mission.separation).min())
                if gap < -tol.clearance:
                    problems.append(f"{a} and {b} closer than the separation by {-gap:.3e} m")
    return problems


# --- the sweep ------------------------------------------------------------------------------


@dataclass
class Outcome:
    kind: str
    name: str
    result: str  # feasible | infeasible | not_converged | SILENT | CRASH
    iterations: int = 0
    seconds: float = 0.0
    final_time: float = math.nan
    detail: list[str] = field(default_factory=list)


def run_one(draft: Draft) -> Outcome:
    start = time.perf_counter()
    try:
        plan = plan_mission(draft.mission)
    except Exception:  # noqa: BLE001 - a crash is a result here
        return Outcome(
            draft.kind,
            draft.name,
            "CRASH",
            seconds=time.perf_counter() - start,
            detail=traceback.format_exc().strip().splitlines()[-3:],
        )
    seconds = time.perf_counter() - start
    out = Outcome(draft.kind, draft.name, "", plan.iterations, seconds, plan.final_time)
    try:
        if plan.feasible:
            problems = recheck(draft.mission, plan)
            out.result, out.detail = ("SILENT", problems) if problems else ("feasible", [])
        else:
            out.result = "infeasible" if plan.converged else "not_converged"
            out.detail = list(plan.reasons)
    except Exception:  # noqa: BLE001
        out.result, out.detail = "CRASH", traceback.format_exc().strip().splitlines()[-3:]
    return out


RESULTS = ("feasible", "infeasible", "not_converged", "SILENT", "CRASH")


def _pct(values: Sequence[float], q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else math.nan


def report(outcomes: Sequence[Outcome], wall_s: float, redraws: int, out=sys.stdout) -> None:
    n = len(outcomes)
    print(
        f"{n} missions, {wall_s:.1f} s wall ({redraws} drafts rejected by the validator and redrawn)",
        file=out,
    )
    print("\nresult shares:", file=out)
    for r in RESULTS:
        k = sum(o.result == r for o in outcomes)
        print(f"  {r:14s} {k:4d}  {100.0 * k / max(n, 1):5.1f} %", file=out)
    kinds = sorted({o.kind for o in outcomes}, key=lambda k: KINDS.index(k) if k in KINDS else 99)
    header = f"{'kind':8s} {'n':>4s} " + " ".join(f"{r[:9]:>9s}" for r in RESULTS)
    header += f" {'it med':>6s} {'it p90':>6s} {'it max':>6s} {'s mean':>7s} {'s med':>6s} {'s max':>6s}"
    print("\nper kind:", file=out)
    print("  " + header, file=out)
    for kind in kinds + ["all"]:
        rows = [o for o in outcomes if kind == "all" or o.kind == kind]
        its = [o.iterations for o in rows if o.result != "CRASH"]
        secs = [o.seconds for o in rows]
        line = f"{kind:8s} {len(rows):4d} " + " ".join(
            f"{sum(o.result == r for o in rows):9d}" for r in RESULTS
        )
        line += (
            f" {_pct(its, 50):6.0f} {_pct(its, 90):6.0f} {max(its, default=0):6d}"
            f" {statistics.fmean(secs) if secs else math.nan:7.2f} {_pct(secs, 50):6.2f} {max(secs, default=0):6.2f}"
        )
        print("  " + line, file=out)
    bad = [o for o in outcomes if o.result != "feasible"]
    if bad:
        print("\nnot feasible:", file=out)
        for o in bad:
            print(
                f"  {o.name}: {o.result} ({o.iterations} it, {o.seconds:.2f} s): {'; '.join(o.detail)[:300]}",
                file=out,
            )


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kinds", default=",".join(KINDS), help=f"comma-separated subset of {','.join(KINDS)}")
    ap.add_argument("-v", "--verbose", action="store_true", help="one line per mission as it is planned")
    ap.add_argument("--dump", metavar="DIR", help="write every mission's YAML into DIR")
    args = ap.parse_args(argv)
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    unknown = [k for k in kinds if k not in GENERATORS]
    if unknown or not kinds or args.count < 1:
        ap.error(f"--kinds from {','.join(KINDS)}; --count >= 1")
    drafts = generate(args.count, args.seed, kinds)
    if args.dump:
        folder = Path(args.dump)
        folder.mkdir(parents=True, exist_ok=True)
        for d in drafts:
            (folder / f"{d.name}.yaml").write_text(d.text)
    start = time.perf_counter()
    outcomes = []
    for d in drafts:
        o = run_one(d)
        outcomes.append(o)
        if args.verbose:
            print(
                f"{o.name:12s} {o.result:13s} T={o.final_time:8.4f} s {o.iterations:3d} it {o.seconds:6.2f} s"
                + (f"  {'; '.join(o.detail)[:200]}" if o.detail else ""),
                flush=True,
            )
    report(outcomes, time.perf_counter() - start, sum(d.rejected_drafts for d in drafts))
    return 1 if any(o.result in ("SILENT", "CRASH") for o in outcomes) else 0


if __name__ == "__main__":
    sys.exit(main())
