"""PX4 flavor details on the wire: target_system checks (evaluate_target_ok), the SET_MODE
ACK, DO_REPOSITION's yaw in radians, MAV_FRAME_BODY_NED setpoints and FORCE_SET."""

from __future__ import annotations

import math
import threading
import time

import pytest
from conftest import FAST, NAN, first_truth, px4_mode, set_mode, takeoff, wait_truth
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.setpoint import PositionTargetTypeMask as T
from companion.sim import VehicleSpec

ACCEPTED, REJECTED = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_TEMPORARILY_REJECTED
POS_IGN, VEL_IGN, ACC_IGN = (
    T.X_IGNORE | T.Y_IGNORE | T.Z_IGNORE,
    T.VX_IGNORE | T.VY_IGNORE | T.VZ_IGNORE,
    T.AX_IGNORE | T.AY_IGNORE | T.AZ_IGNORE,
)
NO_YAW = T.YAW_IGNORE | T.YAW_RATE_IGNORE


class RawStreamer:
    """Sends ``make()`` (a SET_POSITION_TARGET_LOCAL_NED) at ``rate`` Hz; ``make`` may be
    swapped while it runs."""

    def __init__(self, client, make, rate: float = 20.0) -> None:
        self.client, self.make, self.period = client, make, 1.0 / rate
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.client.send(self.make())
            self._stop.wait(self.period)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def target(
    frame: int, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), yaw: float = 0.0
):
    return lambda: mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, int(mask), *pos, *vel, *acc, yaw, 0.0
    )


@pytest.mark.timeout(60)
def test_px4_addressing_set_mode_ack_reposition_yaw_and_frames(make_fleet, clients):
    fleet, port = make_fleet([VehicleSpec(flavor="px4", params=FAST)])
    client = clients(port)
    client.heartbeat()

    # --- evaluate_target_ok: commands and parameter requests need PX4's own system id.
    before = time.monotonic()
    client.send(
        mav.MAVLink_command_long_message(
            0, 0, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_SYSTEM_TIME, 0, 0, 0, 0, 0, 0
        )
    )
    client.send(mav.MAVLink_param_request_read_message(0, 0, b"MIS_TAKEOFF_ALT", -1))
    # ... except REQUEST_AUTOPILOT_CAPABILITIES (broadcast, any component).
    client.send(
        mav.MAVLink_command_long_message(
            0, 0, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0
        )
    )
    ack = client.wait_message("COMMAND_ACK", 2.0, after=before)
    assert ack is not None and ack.command == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
    assert ack.result == ACCEPTED
    time.sleep(0.5)
    assert not any(a.command == mav.MAV_CMD_REQUEST_MESSAGE for t, a in client.acks if t >= before)
    assert "MIS_TAKEOFF_ALT" not in client.param_values
    assert client.param_get("MIS_TAKEOFF_ALT") is not None  # addressed to sysid 1: answered

    # --- SET_MODE (11) is acknowledged as DO_SET_MODE (176), as PX4 does.
    before = time.monotonic()
    client.send(
        mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_mode("AUTO.LOITER"))
    )
    ack = client.wait_message("COMMAND_ACK", 2.0, after=before)
    assert ack is not None and ack.command == mav.MAV_CMD_DO_SET_MODE and ack.result == ACCEPTED

    # --- DO_REPOSITION param4 is a yaw in radians.
    takeoff(client, fleet)
    assert client.command(mav.MAV_CMD_DO_REPOSITION, -1, 0, 0, 1.0, NAN, NAN, NAN) == ACCEPTED
    assert wait_truth(fleet, 0, lambda s: abs(s.yaw - 1.0) < 0.03, 5.0), fleet.truth(0).yaw

    # --- FORCE_SET with the acceleration used is ignored: no stream, OFFBOARD refused.
    stream = RawStreamer(client, target(mav.MAV_FRAME_LOCAL_NED, POS_IGN | VEL_IGN | T.FORCE_SET | NO_YAW))
    try:
        time.sleep(1.2)
        assert set_mode(client, "OFFBOARD") == REJECTED
        # BODY_NED velocity (MAVSDK's set_velocity_body): rotated by the current yaw.
        stream.make = target(mav.MAV_FRAME_BODY_NED, POS_IGN | ACC_IGN | NO_YAW, vel=(1.0, 0.0, 0.0))
        time.sleep(1.2)
        assert set_mode(client, "OFFBOARD") == ACCEPTED
        assert first_truth(fleet, 0, lambda s: s.mode == "OFFBOARD", 1.0)
        want = (math.cos(1.0), math.sin(1.0), 0.0)
        assert first_truth(fleet, 0, lambda s: s.setpoint_velocity == pytest.approx(want, abs=0.05), 1.0)
        # (drag is made up by the velocity integrator within a few seconds)
        assert wait_truth(fleet, 0, lambda s: s.velocity == pytest.approx(want, abs=0.15), 8.0)
        s = fleet.truth(0)
        # FORCE_SET without acceleration is a normal setpoint (PX4 refuses force only when
        # afx..afz are used): this position target is flown, offboard does not time out.
        here = s.position
        goal = (here[0] + 1.0, here[1] - 1.0, -3.0)
        stream.make = target(
            mav.MAV_FRAME_LOCAL_NED, VEL_IGN | ACC_IGN | T.FORCE_SET | T.YAW_RATE_IGNORE, pos=goal, yaw=1.0
        )
        assert wait_truth(fleet, 0, lambda s: math.dist(s.position, goal) < 0.15, 6.0)
        assert fleet.truth(0).mode == "OFFBOARD"
    finally:
        stream.stop()
