"""MAVProxy (a declared test dependency: the test fails, it does not skip, without it) flies
both flavors headless, driven through its command line on stdin.

* ArduPilot: ``mode guided`` / ``arm throttle`` / ``takeoff 5`` -- MAVProxy's usual Copter
  sequence. It works only because MAVProxy asks for telemetry on connecting
  (REQUEST_DATA_STREAM), as a real Copter, whose SRn_* rates default to 0, requires.
* PX4: MAVProxy's ``takeoff N`` sends MAV_CMD_NAV_TAKEOFF with param7 = N unchanged, which
  PX4 reads as an AMSL altitude; below home + MIS_TAKEOFF_ALT PX4 uses that minimum
  (navigator/takeoff.cpp). So the PX4 equivalent is ``param set MIS_TAKEOFF_ALT 5``,
  ``arm throttle``, ``takeoff 5``. Mode names are pymavlink's px4_map (``mode TAKEOFF``,
  ``mode LOITER`` ...).

Every step waits for its effect on the simulator's true state, each with a bound.
"""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from conftest import wait_truth

from companion.sim import VehicleSpec

MAVPROXY_MODULES = "arm,mode,cmdlong,param"


class MavProxy:
    """``python -m MAVProxy.mavproxy`` on ``udpin:127.0.0.1:port``, commands on its stdin."""

    def __init__(self, port: int, workdir) -> None:
        import MAVProxy  # noqa: F401  (a missing package is a failure, not a skip)

        self.log_path = workdir / "mavproxy.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "MAVProxy.mavproxy",
                f"--master=udpin:127.0.0.1:{port}",
                "--no-state",
                f"--default-modules={MAVPROXY_MODULES}",
            ],
            stdin=subprocess.PIPE,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=workdir,
        )

    def send(self, line: str) -> None:
        assert self.proc.poll() is None, self.output()
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def wait_output(self, text: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while text not in self.output():
            assert time.monotonic() < deadline, f"MAVProxy never printed {text!r}:\n{self.output()}"
            time.sleep(0.1)

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.wait(3.0)
            except (OSError, subprocess.TimeoutExpired, AssertionError):
                self.proc.kill()
                self.proc.wait(3.0)
        self._log.close()


@pytest.fixture
def mavproxy(tmp_path):
    made = []

    def factory(port: int) -> MavProxy:
        m = MavProxy(port, tmp_path)
        made.append(m)
        return m

    yield factory
    for m in made:
        m.close()


def _until(fleet, predicate, timeout: float, proxy: MavProxy, what: str) -> None:
    assert wait_truth(fleet, 0, predicate, timeout), (
        f"{what}: {fleet.truth(0)}\n--- MAVProxy output ---\n{proxy.output()[-3000:]}"
    )


@pytest.mark.timeout(40)
def test_mavproxy_flies_ardupilot_guided_takeoff(make_fleet, mavproxy):
    fleet, port = make_fleet([VehicleSpec(flavor="ardupilot")])
    proxy = mavproxy(port)
    # A Copter sends no telemetry until asked; MAVProxy asks for it.
    from pymavlink.dialects.v20 import ardupilotmega as mav

    def streaming(_s) -> bool:
        return (
            fleet.call(lambda v: v.links[0].streams.interval(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT), 0)
            is not None
        )

    # MAVProxy requests them (REQUEST_DATA_STREAM, all groups) every 15 s and whenever its
    # streamrate setting changes: change it rather than wait.
    proxy.wait_output("online system 1", 15.0)
    proxy.send("set streamrate 5")
    _until(fleet, streaming, 10.0, proxy, "MAVProxy did not request streams")
    interval = fleet.call(lambda v: v.links[0].streams.interval(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT), 0)
    assert interval == pytest.approx(0.2)
    proxy.send("mode guided")
    _until(fleet, lambda s: s.mode == "GUIDED", 5.0, proxy, "mode guided")
    proxy.send("arm throttle")
    _until(fleet, lambda s: s.armed, 5.0, proxy, "arm throttle")
    proxy.send("takeoff 5")
    _until(fleet, lambda s: not s.on_ground, 5.0, proxy, "takeoff 5")
    _until(fleet, lambda s: s.position[2] < -4.8, 15.0, proxy, "climb to 5 m")
    time.sleep(1.0)
    s = fleet.truth(0)
    assert s.position[2] == pytest.approx(-5.0, abs=0.25) and s.mode == "GUIDED" and s.armed


@pytest.mark.timeout(40)
def test_mavproxy_flies_px4_takeoff(make_fleet, mavproxy):
    fleet, port = make_fleet([VehicleSpec(flavor="px4")])
    proxy = mavproxy(port)
    # MAVProxy's param module fetches the list first; re-send until the value lands.
    deadline = time.monotonic() + 15.0
    while fleet.vehicle(0).params["MIS_TAKEOFF_ALT"] != 5.0 and time.monotonic() < deadline:
        proxy.send("param set MIS_TAKEOFF_ALT 5")
        fleet.wait_until(lambda f: f.vehicle(0).params["MIS_TAKEOFF_ALT"] == 5.0, 1.0)
    assert fleet.vehicle(0).params["MIS_TAKEOFF_ALT"] == 5.0, proxy.output()[-3000:]
    proxy.send("arm throttle")
    _until(fleet, lambda s: s.armed, 5.0, proxy, "arm throttle")
    proxy.send("takeoff 5")  # param7 = 5 m AMSL: below home, PX4 uses MIS_TAKEOFF_ALT
    _until(fleet, lambda s: s.mode == "AUTO.TAKEOFF", 5.0, proxy, "takeoff 5")
    _until(
        fleet,
        lambda s: s.mode == "AUTO.LOITER" and s.position[2] < -4.7,
        20.0,
        proxy,
        "climb to 5 m, then Hold",
    )
    s = fleet.truth(0)
    assert s.position[2] == pytest.approx(-5.0, abs=0.3) and s.armed and not s.on_ground
