"""Before anything arms: is a vehicle ready, is it already flying, can it reach its start?

Pure checks of one vehicle's telemetry (its own local NED frame) against the mission; each
returns why not as text, or nothing. The executor asks them while a mission waits.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.mavlink.flavors import Flavor
from companion.mavlink.vehicle import Telemetry
from companion.mission.frames import mission_to_vehicle_ned
from companion.mission.model import GeoPoint, Mission
from companion.scvx.geometry import band_segment_distance

#: Minimum climb for a takeoff: a start point less than this above the vehicle is refused.
MIN_CLIMB_M = 1.0
#: A position older than this does not count as having one.
POSITION_MAX_AGE_S = 1.0
AIRBORNE_STATES = (mav.MAV_LANDED_STATE_IN_AIR, mav.MAV_LANDED_STATE_TAKEOFF, mav.MAV_LANDED_STATE_LANDING)


def not_ready(tel: Telemetry, now: float) -> str:
    """What is missing before this vehicle may arm ("" when nothing is)."""
    missing = []
    if tel.system_id is None or tel.heartbeats == 0:
        missing.append("no heartbeat")
    if tel.origin is None:
        missing.append("no GPS_GLOBAL_ORIGIN")
    if tel.position is None or now - tel.position_time > POSITION_MAX_AGE_S:
        missing.append("no LOCAL_POSITION_NED")
    if tel.altitude_amsl is None:
        missing.append("no GLOBAL_POSITION_INT")
    if tel.armed:
        # on the ground (a landing just ended, PX4 disarms 2 s later) or not known yet
        missing.append("armed: waiting for it to disarm on the ground")
    elif not tel.prearm_ok:
        missing.append("pre-arm checks not passing (SYS_STATUS)")
    return ", ".join(missing)


def airborne_problem(tel: Telemetry, flavor: Flavor) -> str | None:
    """A vehicle flying before the mission is not this mission's: a daemon that died in flight
    (and was restarted) or a pilot flies it, and its failsafe or pilot holds it. Taking it over
    would fly a straight transfer from wherever it is, rod or no rod: the mission is refused,
    the vehicle is left alone (land it first)."""
    if tel.armed and tel.landed_state in AIRBORNE_STATES:
        return (
            f"already airborne in {flavor.mode_name(tel.custom_mode)} before the mission (not "
            "armed by this mission: left to its pilot or failsafe); land it first"
        )
    return None


def takeoff_problem(
    tel: Telemetry, start_local: np.ndarray, start_mission: np.ndarray, origin: GeoPoint, mission: Mission
) -> str | None:
    """A start point the vehicle cannot reach safely: less than MIN_CLIMB_M above it, or a
    climb-and-transfer path (straight up to the start height, then across) through a keep-out."""
    if tel.position is None:  # asked once not_ready() is empty: never
        return "no LOCAL_POSITION_NED"
    climb = tel.position[2] - start_local[2]  # NED: up is -z
    if climb < MIN_CLIMB_M:
        return (
            f"start point is {climb:.2f} m above the vehicle (its own estimate); "
            f"at least {MIN_CLIMB_M:g} m needed to take off"
        )
    here = mission_to_vehicle_ned(tel.position, origin, mission.origin)  # the mission frame
    above = np.array([here[0], here[1], start_mission[2]])
    pa, pb = np.array([here, above]), np.array([above, start_mission])
    for k, cyl in enumerate(mission.obstacles):
        gap = float(band_segment_distance(pa, pb, np.asarray(cyl.center), cyl.z_range).min()) - cyl.keep_out
        if gap < 0:
            return (
                f"the way from the vehicle ({here[0]:.1f}, {here[1]:.1f}) to its start point passes "
                f"{-gap:.2f} m inside obstacles[{k}]'s keep-out"
            )
    return None
