"""PNG figures of a plan, after the seed's Figures 1-7 (matplotlib, no display needed).

Axes are drawn east / north / up (up = -down) so that pictures look like maps; the data stay NED.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from companion.mission.model import Mission  # noqa: E402
from companion.plan.planner import Plan, plan_mission  # noqa: E402
from companion.plan.trajectory import VehicleTrajectory  # noqa: E402

if TYPE_CHECKING:  # types only: plots need nothing else from the daemon
    from companion.daemon.flight_report import FlightReport, FlownTrack

PAIR_COLOURS = ("tab:red", "tab:blue")


def _colours(n: int) -> list[str | tuple[float, float, float, float]]:
    if n <= 2:
        return list(PAIR_COLOURS[:n])
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


def _dense(plan: Plan, name: str, rate: float = 50.0):
    tr = plan.trajectories[name]
    t = np.linspace(0.0, tr.final_time, max(int(tr.final_time * rate), 2))
    return tr.sample(t)


def _draw_rods(ax, plan: Plan, mission: Mission, three_d: bool) -> None:
    _draw_rod_segments(ax, {n: tr.position for n, tr in plan.trajectories.items()}, mission, three_d)


def _draw_rod_segments(ax, positions: Mapping[str, np.ndarray], mission: Mission, three_d: bool) -> None:
    """A black segment per link at each row of the vehicles' positions (NED, row-paired)."""
    for link in mission.links:
        a, b = (positions[n] for n in link.between)
        for pa, pb in zip(a, b):
            if three_d:
                ax.plot([pa[1], pb[1]], [pa[0], pb[0]], [-pa[2], -pb[2]], color="k", lw=0.8)
            else:
                ax.plot([pa[1], pb[1]], [pa[0], pb[0]], color="k", lw=0.8)


def _draw_cylinders(ax, plan: Plan, mission: Mission, three_d: bool) -> None:
    zs = np.concatenate([tr.position[:, 2] for tr in plan.trajectories.values()])
    _draw_cylinder_shapes(ax, mission, zs, three_d)


def _draw_cylinder_shapes(ax, mission: Mission, zs: np.ndarray, three_d: bool) -> None:
    """Pillars in green (keep-out margin dashed in 2-D); ``zs`` (NED z, m) sizes unbounded ones in 3-D."""
    theta = np.linspace(0, 2 * np.pi, 60)
    for ob in mission.obstacles:
        n, e = ob.center
        if three_d:
            lo, hi = ob.z_range if ob.z_range else (zs.min() - 1.0, max(zs.max() + 1.0, 0.0))
            T, Z = np.meshgrid(theta, np.linspace(-hi, -lo, 2))
            ax.plot_surface(
                e + ob.radius * np.sin(T), n + ob.radius * np.cos(T), Z, color="tab:green", alpha=0.35
            )
        else:
            ax.fill(
                e + ob.radius * np.sin(theta), n + ob.radius * np.cos(theta), color="tab:green", alpha=0.5
            )
            if ob.margin > 0:
                ax.plot(e + ob.keep_out * np.sin(theta), n + ob.keep_out * np.cos(theta), "g--", lw=0.8)


def plot_xy(plan: Plan, mission: Mission, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 6))
    _draw_cylinders(ax, plan, mission, False)
    _draw_rods(ax, plan, mission, False)
    for colour, name in zip(_colours(len(plan.trajectories)), plan.trajectories):
        s = _dense(plan, name)
        ax.plot(s.position[:, 1], s.position[:, 0], color=colour, label=name)
        ax.plot(*plan.trajectories[name].position[:, [1, 0]].T, ".", color=colour, ms=3)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal")
    ax.legend()
    ax.set_title(f"{plan.mission}: horizontal view, T = {plan.final_time:.3f} s")
    return _save(fig, path)


def plot_3d(plan: Plan, mission: Mission, path: Path) -> Path:
    fig = plt.figure(figsize=(8, 6))
    ax = fig.add_subplot(projection="3d")
    _draw_cylinders(ax, plan, mission, True)
    _draw_rods(ax, plan, mission, True)
    for colour, name in zip(_colours(len(plan.trajectories)), plan.trajectories):
        p = _dense(plan, name).position
        ax.plot(p[:, 1], p[:, 0], -p[:, 2], color=colour, label=name)
    ax.set_xlabel("east [m]"), ax.set_ylabel("north [m]"), ax.set_zlabel("up [m]"), ax.legend()
    ax.set_title(f"{plan.mission}: T = {plan.final_time:.3f} s")
    return _save(fig, path)


def plot_iterations(plan: Plan, mission: Mission, path: Path) -> Path:
    """Seed Figure 2: the initial guess (dashed) and every SCvx iterate, light to dark."""
    fig, ax = plt.subplots(figsize=(7, 5))
    from companion.plan.planner import build_problem

    for group in plan.groups:
        vehicles = [mission.vehicle(n) for n in group.vehicles]
        if group.iterate_positions:
            problem = build_problem(mission, vehicles)
            guess = problem.unpack(problem.initial_guess())["p"]
            for k in range(len(group.vehicles)):
                ax.plot(
                    guess[k][:, 1], guess[k][:, 0], "k--", lw=1, label="initial guess" if k == 0 else None
                )
        n = len(group.iterate_positions)
        for i, positions in enumerate(group.iterate_positions):
            shade = plt.get_cmap("viridis")(i / max(n - 1, 1))
            last = i == n - 1
            for name, p in positions.items():
                label = (
                    (f"iteration {i + 1}" if last else ("iterations" if i == 0 else None))
                    if name == group.vehicles[0]
                    else None
                )
                ax.plot(p[:, 1], p[:, 0], color=shade, lw=2 if last else 0.8, label=label)
    _draw_cylinders(ax, plan, mission, False)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal")
    ax.set_title("SCvx iterates"), ax.legend(fontsize=8)
    return _save(fig, path)


def plot_norms(plan: Plan, mission: Mission, path: Path) -> Path:
    """Seed Figure 4: |v| and |a| against their bounds (red)."""
    fig, (av, aa) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for colour, v in zip(_colours(len(mission.vehicles)), mission.vehicles):
        tr = plan.trajectories[v.name]
        s = _dense(plan, v.name)
        av.plot(s.t, np.linalg.norm(s.velocity, axis=1), color=colour, label=v.name)
        aa.step(tr.t, np.linalg.norm(tr.thrust_accel, axis=1), where="pre", color=colour, label=v.name)
        av.axhline(v.limits.max_speed, color="red", lw=1)
        aa.axhline(v.limits.max_thrust_accel, color="red", lw=1)
    av.set_ylabel("|v| [m/s]"), aa.set_ylabel("|a| thrust [m/s²]"), aa.set_xlabel("t [s]")
    av.legend(fontsize=8)
    return _save(fig, path)


def plot_fixed_times(mission: Mission, final_time: float, path: Path) -> Path:
    """Seed Figure 1: minimum-energy trajectories for three fixed final times."""
    fig, ax = plt.subplots(figsize=(7, 5))
    for factor in (1.05, 1.5, 2.0):
        T = max(final_time, 0.1) * factor
        fixed = dataclasses.replace(mission, planner=dataclasses.replace(mission.planner, final_time=T))
        plan = plan_mission(fixed)
        for name in plan.trajectories:
            s = _dense(plan, name)
            along = np.linalg.norm(s.position[:, :2] - s.position[0, :2], axis=1)  # horizontal distance
            ax.plot(
                along, -s.position[:, 2], label=f"T = {T:.2f} s" + ("" if plan.feasible else " (infeasible)")
            )
    ax.set_xlabel("horizontal distance from start [m]"), ax.set_ylabel("up [m]"), ax.legend()
    ax.set_title("fixed final time, minimum energy")
    return _save(fig, path)


def write_plots(plan: Plan, mission: Mission, out_dir: str | Path) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [
        plot_xy(plan, mission, out / "trajectory_xy.png"),
        plot_3d(plan, mission, out / "trajectory_3d.png"),
        plot_norms(plan, mission, out / "norms.png"),
        plot_iterations(plan, mission, out / "iterations.png"),
    ]
    if len(mission.vehicles) == 1 and not mission.links and plan.free_time:
        written.append(plot_fixed_times(mission, plan.final_time, out / "fixed_final_times.png"))
    return written


# ------------------------------------------------------------------ flown vs planned (post-flight)
def _flown_at(track: FlownTrack, t: np.ndarray) -> np.ndarray:
    """A flown track's positions at times t (linear interpolation), NED m."""
    return np.stack([np.interp(t, track.t, track.position[:, k]) for k in range(3)], axis=-1)


def plot_flight_xy(
    mission: Mission,
    trajectories: Mapping[str, VehicleTrajectory],
    tracks: Mapping[str, FlownTrack],
    report: FlightReport,
    path: Path,
    rod_instants: int = 6,
) -> Path:
    """Horizontal view like trajectory_xy: planned dashed, flown solid, flown rods in black."""
    fig, ax = plt.subplots(figsize=(7, 6))
    zs = np.concatenate([tr.position[:, 2] for tr in tracks.values()])
    _draw_cylinder_shapes(ax, mission, zs, False)
    if mission.links:
        # Over the flight proper, not the hover at the goal that the log may go on recording.
        horizon = report.flight_time_s if report.flight_time_s is not None else report.t_end_s
        instants = np.linspace(0.0, min(horizon, report.t_end_s), rod_instants)
        _draw_rod_segments(ax, {n: _flown_at(tr, instants) for n, tr in tracks.items()}, mission, False)
    for colour, v in zip(_colours(len(mission.vehicles)), mission.vehicles):
        tr = trajectories[v.name]
        planned = tr.sample(np.linspace(0.0, tr.final_time, max(int(tr.final_time * 50), 2))).position
        flown = tracks[v.name].position[tracks[v.name].t >= 0.0]
        ax.plot(planned[:, 1], planned[:, 0], "--", color=colour, lw=1, label=f"{v.name} planned")
        ax.plot(flown[:, 1], flown[:, 0], "-", color=colour, label=f"{v.name} flown")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    ax.set_title(
        f"{mission.name}: planned (dashed) vs flown, max tracking error {report.max_tracking_error_m:.3f} m"
    )
    return _save(fig, path)


def plot_rod_length(report: FlightReport, path: Path, band_rel: float = 0.05) -> Path:
    """Flown rod length per link against time, nominal length and a ±band_rel band."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for colour, link in zip(_colours(len(report.links)), report.links):
        label = f"{link.between[0]}-{link.between[1]}"
        ax.plot(link.t, link.flown_length_m, color=colour, label=label)
        ax.axhline(link.length_m, color=colour, ls="--", lw=0.8)
        ax.axhspan(link.length_m * (1 - band_rel), link.length_m * (1 + band_rel), color=colour, alpha=0.1)
    ax.set_xlabel("t [s]"), ax.set_ylabel("rod length [m]"), ax.legend(fontsize=8)
    ax.set_title(f"flown rod length (nominal dashed, ±{100 * band_rel:g} % shaded)")
    return _save(fig, path)


def plot_tracking_error(mission: Mission, report: FlightReport, path: Path) -> Path:
    """|flown - planned| per vehicle against time."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for colour, v in zip(_colours(len(mission.vehicles)), mission.vehicles):
        r = report.vehicles[v.name]
        ax.plot(r.t, r.tracking_error_m, color=colour, label=v.name)
    ax.axvline(report.planned_final_time_s, color="k", ls=":", lw=0.8, label="planned final time")
    ax.set_xlabel("t [s]"), ax.set_ylabel("tracking error [m]"), ax.legend(fontsize=8)
    ax.set_title("tracking error |flown - planned|")
    return _save(fig, path)


def write_flight_plots(
    mission: Mission,
    trajectories: Mapping[str, VehicleTrajectory],
    tracks: Mapping[str, FlownTrack],
    report: FlightReport,
    out_dir: str | Path,
) -> list[Path]:
    """flight_xy.png, rod_length.png (only with links) and tracking_error.png in out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [plot_flight_xy(mission, trajectories, tracks, report, out / "flight_xy.png")]
    if report.links:
        written.append(plot_rod_length(report, out / "rod_length.png"))
    written.append(plot_tracking_error(mission, report, out / "tracking_error.png"))
    return written


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
