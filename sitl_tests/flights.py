"""Flying missions with the daemon on a simulated fleet, for the integration tests.

``flying`` starts a SimFleet with one vehicle per mission vehicle, on the ground below its
start point (so every vehicle has its own home and local origin), and a Daemon pointed at
them; a TruthRecorder samples the simulator's TRUE state in the mission frame meanwhile.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np
from conftest import free_port_block

from companion.daemon.config import DaemonConfig, VehicleConfig
from companion.daemon.executor import MissionState
from companion.daemon.service import Daemon
from companion.demo import SIM_DRAG_PER_S
from companion.scvx.geometry import segment_point_distance
from companion.sim import SimFleet
from companion.sim.fleet import mission_specs

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "mission_configs"


class TruthRecorder:
    """Samples every vehicle's true mission-frame position at ~50 Hz in a thread."""

    def __init__(self, fleet: SimFleet, names) -> None:
        self.fleet, self.names = fleet, list(names)
        self.samples = []  # (wall time, {name: position})
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.samples.append(
                (time.time(), {n: np.array(self.fleet.mission_position(n)) for n in self.names})
            )
            self._stop.wait(0.02)

    def between(self, t_from: float, t_to: float):
        return [s for t, s in self.samples if t_from <= t <= t_to]

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)


@contextmanager
def flying(mission, flavor: str, tmp_path: Path, gcs_port: int = 0, vehicle_spec=None, **config):
    """``vehicle_spec``: VehicleSpec fields to change on every simulated vehicle (a dict), or
    a function (index, spec) -> spec; ``config``: DaemonConfig fields."""
    origin, specs = mission_specs(mission, flavor)
    if isinstance(vehicle_spec, dict):
        specs = [replace(s, **vehicle_spec) for s in specs]
    elif vehicle_spec is not None:
        specs = [vehicle_spec(i, s) for i, s in enumerate(specs)]
    base = free_port_block(len(specs))
    cfg = DaemonConfig(
        vehicles=tuple(
            VehicleConfig(v.name, f"udpin:127.0.0.1:{base + i}", flavor, drag_per_s=SIM_DRAG_PER_S)
            for i, v in enumerate(mission.vehicles)
        ),
        **{
            "log_dir": tmp_path,
            "mission_dir": tmp_path,
            "health_timeout_s": 30.0,
            "hold_then_land_s": 1.5,
            **config,
        },
    )
    with (
        SimFleet(specs, api_port_base=base, gcs_port=gcs_port, mission_origin=origin) as fleet,
        Daemon(cfg, run_name="flight") as daemon,
    ):
        recorder = TruthRecorder(fleet, [v.name for v in mission.vehicles])
        try:
            yield fleet, daemon, recorder
        finally:
            recorder.stop()


def flight_window(daemon):
    start = daemon.events.find("mission_start")[0]["t0_unix"]
    end = daemon.events.find("mission_complete")[0]["time"]
    return start, end


def fly_and_land(daemon, mission):
    run = daemon.fly(mission)
    state = daemon.wait(timeout=90)
    assert state is MissionState.COMPLETE, run.executor.outcome.reason
    run.executor.land()
    assert daemon.wait(states=(MissionState.FINISHED,), timeout=45) is MissionState.FINISHED
    return run


def wait_flying(daemon, seconds: float = 1.0):
    assert daemon.wait(states=(MissionState.FLYING,), timeout=60) is MissionState.FLYING
    time.sleep(seconds)


def truth_mode(fleet, i):
    return fleet.truth(i).mode


def assert_rod_and_pillar(mission, samples, rod_tolerance_rel=0.05):
    link = mission.links[0]
    a, b = link.between
    lengths = np.array([np.linalg.norm(s[a] - s[b]) for s in samples])
    assert np.abs(lengths - link.length).max() <= rod_tolerance_rel * link.length, (
        f"rod length {lengths.min():.3f}..{lengths.max():.3f} m, nominal {link.length} m"
    )
    for cyl in mission.obstacles:
        centre = np.asarray(cyl.center)
        pa = np.array([s[a][:2] for s in samples])
        pb = np.array([s[b][:2] for s in samples])
        clearance = segment_point_distance(pa, pb, centre) - cyl.radius
        assert clearance.min() > 0.0, f"rod segment entered the pillar by {-clearance.min():.3f} m"
