"""Post-flight analysis: what was flown (from a .tlog) against what was planned.

Inputs are the mission, its planned trajectories (mission frame, NED, SI) and the telemetry the
daemon recorded. Each vehicle reports LOCAL_POSITION_NED in *its own* local frame (NED metres
from its GPS_GLOBAL_ORIGIN); :func:`read_tracks` maps those samples exactly into the mission
frame with :mod:`companion.mission.frames`, and :func:`flight_report` measures them: tracking
error against :meth:`VehicleTrajectory.sample`, rod lengths, obstacle clearance (with the
planner's own geometry), separation, goal errors and the flight time.

Times are seconds since the mission's shared start ``t0`` (the instant the plans' t = 0 was
flown). Metrics are taken over the flight window [0, t_end], where t_end is the last telemetry
sample; samples before t0 are kept in the tracks (for plots) but not measured.

.tlog format: records of an 8-byte big-endian Unix time in microseconds followed by the packet
bytes. A record may hold *several* packets (an inbound UDP datagram is recorded whole, and
senders batch packets into one datagram); pymavlink's log reader assumes one packet per record
and loses the rest, so records are split here (see :func:`_tlog_packets`) and each packet is
decoded with pymavlink.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mission.frames import mission_to_vehicle_ned, mission_to_vehicle_rotation
from companion.mission.model import GeoPoint, Mission
from companion.plan.trajectory import VehicleTrajectory
from companion.scvx.geometry import clip_segments_to_band, in_height_band, segment_point_distance

#: MAVLink component id of an autopilot; telemetry from any other component is not the vehicle's.
AUTOPILOT_COMPONENT = 1
#: How much telemetry before t0 a track keeps (take-off / hold before the start), s.
PRE_START_S = 5.0

_STAMP = struct.Struct(">Q")
_V1_MAGIC, _V2_MAGIC = 0xFE, 0xFD
_SIGNED_FLAG = 0x01  # MAVLink 2 incompat flag: a 13-byte signature follows the checksum
_WANTED = (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)


# --------------------------------------------------------------------------------------- tracks
@dataclass(frozen=True)
class FlownTrack:
    """One vehicle's flown states, mission frame (NED m, m/s), sorted by time."""

    name: str
    t: np.ndarray  # (M,) s since the mission's shared start t0
    position: np.ndarray  # (M, 3) mission-frame NED m
    velocity: np.ndarray  # (M, 3) mission-frame NED m/s


@dataclass(frozen=True)
class _Packet:
    unix_time: float  # s, the record's stamp
    system: int
    component: int
    msgid: int
    data: bytes


def _packet_length(buf: bytes, pos: int) -> int | None:
    """Total length of the MAVLink packet starting at buf[pos] (magic byte), or None if the
    header is incomplete. v1: 6-byte header + payload + 2 CRC; v2: 10 + payload + 2 (+ 13)."""
    if pos + 3 > len(buf):
        return None
    if buf[pos] == _V1_MAGIC:
        return 8 + buf[pos + 1]
    signed = buf[pos + 2] & _SIGNED_FLAG
    return 12 + buf[pos + 1] + (13 if signed else 0)


def _tlog_packets(buf: bytes) -> Iterator[_Packet]:
    """Every packet of a .tlog image, with its record's stamp, header fields parsed.

    A record is a stamp followed by one or more packets. After a packet, the next byte is either
    another packet's magic (0xFD / 0xFE) or the first byte of the next stamp, which is 0x00 for
    any Unix time in microseconds before the year 4000 (< 2**56) - so records split
    unambiguously. Bytes that start neither are skipped until a stamp followed by a magic byte
    is found again (a torn write, or garbage recorded from the wire).
    """
    pos, n = 0, len(buf)
    while pos + 9 <= n:
        (usec,) = _STAMP.unpack_from(buf, pos)
        if usec >> 56 or buf[pos + 8] not in (_V1_MAGIC, _V2_MAGIC):
            pos += 1  # resynchronise
            continue
        unix_time = usec * 1e-6
        pos += 8
        while pos < n and buf[pos] in (_V1_MAGIC, _V2_MAGIC):
            length = _packet_length(buf, pos)
            if length is None or pos + length > n:
                return  # truncated tail (the log was still being written)
            if buf[pos] == _V1_MAGIC:
                system, component, msgid = buf[pos + 3], buf[pos + 4], buf[pos + 5]
            else:
                system, component = buf[pos + 5], buf[pos + 6]
                msgid = int.from_bytes(buf[pos + 7 : pos + 10], "little")
            yield _Packet(unix_time, system, component, msgid, buf[pos : pos + length])
            pos += length


def _decode(parser: mavlink.MAVLink, packet: _Packet):
    """The pymavlink message of a packet, or None if it fails its checksum."""
    try:
        return parser.decode(bytearray(packet.data))
    except Exception:  # pymavlink raises MAVError (or struct.error) on a corrupt packet
        return None


@dataclass
class _Raw:
    """What one vehicle sent, as recorded: samples in its own local frame."""

    times: list[float]
    local: list[tuple[float, ...]]  # (time_boot_ms, x, y, z, vx, vy, vz)
    origins: list[tuple[float, GeoPoint]]  # (unix time, GPS_GLOBAL_ORIGIN)


def _scan(tlog_path: Path, system_ids: Mapping[str, int]) -> dict[str, _Raw]:
    by_system = {sid: name for name, sid in system_ids.items()}
    raw = {name: _Raw([], [], []) for name in system_ids}
    parser = mavlink.MAVLink(None)
    for packet in _tlog_packets(tlog_path.read_bytes()):
        # Header filter first: only the autopilots' two messages are decoded (fast on big logs).
        if (
            packet.component != AUTOPILOT_COMPONENT
            or packet.system not in by_system
            or packet.msgid not in _WANTED
        ):
            continue
        msg = _decode(parser, packet)
        if msg is None:
            continue
        r = raw[by_system[packet.system]]
        if packet.msgid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            r.times.append(packet.unix_time)
            r.local.append((msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
        else:
            origin = GeoPoint(lat=msg.latitude / 1e7, lon=msg.longitude / 1e7, alt=msg.altitude / 1000.0)
            r.origins.append((packet.unix_time, origin))
    return raw


def _origin_before(raw: _Raw, t0_unix: float) -> GeoPoint | None:
    """The last GPS_GLOBAL_ORIGIN recorded at or before t0 (the frame the flight was flown in)."""
    before = [(t, o) for t, o in raw.origins if t <= t0_unix]
    return max(before, key=lambda item: item[0])[1] if before else None


def _to_mission_frame(
    name: str,
    raw: _Raw,
    vehicle_origin: GeoPoint,
    mission_origin: GeoPoint,
    t0_unix: float,
    t_end_unix: float | None,
) -> FlownTrack:
    times = np.asarray(raw.times, float)
    local = np.asarray(raw.local, float).reshape(-1, 7)
    keep = times >= t0_unix - PRE_START_S
    if t_end_unix is not None:
        keep &= times <= t_end_unix
    times, local = times[keep], local[keep]
    # The same packet can be recorded twice (two links into one log): keep the first receipt.
    _, first = np.unique(local, axis=0, return_index=True)
    first.sort()
    times, local = times[first], local[first]
    order = np.argsort(times, kind="stable")
    times, local = times[order], local[order]
    # Swapping the origins turns mission -> vehicle into vehicle -> mission (exact, via ECEF).
    position = mission_to_vehicle_ned(local[:, 1:4], vehicle_origin, mission_origin)
    velocity = local[:, 4:7] @ mission_to_vehicle_rotation(vehicle_origin, mission_origin).T
    return FlownTrack(name, times - t0_unix, position, velocity)


def read_tracks(
    tlog_path: str | Path,
    system_ids: Mapping[str, int],
    mission_origin: GeoPoint,
    t0_unix: float,
    origins: Mapping[str, GeoPoint] | None = None,
    t_end_unix: float | None = None,
) -> dict[str, FlownTrack]:
    """Each vehicle's LOCAL_POSITION_NED telemetry from a .tlog, in the mission frame.

    ``system_ids`` maps vehicle name -> MAVLink system id; only packets from that system's
    autopilot (component 1) count - the daemon's own messages (component 191) and other systems
    are ignored. A vehicle's local origin is ``origins[name]`` if given, else the last
    GPS_GLOBAL_ORIGIN it sent at or before ``t0_unix`` (note: degE7 rounds it by up to ~6 mm).
    Time is the record stamp, returned as seconds since ``t0_unix``; samples outside
    [t0 - 5 s, t_end_unix] are dropped. Raises ValueError for a vehicle without an origin or
    without samples.
    """
    path = Path(tlog_path)
    raw = _scan(path, system_ids)
    tracks: dict[str, FlownTrack] = {}
    for name, sid in system_ids.items():
        origin = (
            origins[name] if origins is not None and name in origins else _origin_before(raw[name], t0_unix)
        )
        if origin is None:
            raise ValueError(
                f"{path}: vehicle {name!r} (system {sid}): no GPS_GLOBAL_ORIGIN from its autopilot "
                f"before t0 and none given; cannot place its local NED frame"
            )
        track = _to_mission_frame(name, raw[name], origin, mission_origin, t0_unix, t_end_unix)
        if track.t.size == 0:
            raise ValueError(
                f"{path}: vehicle {name!r} (system {sid}): no LOCAL_POSITION_NED from its autopilot "
                f"between t0 - {PRE_START_S:g} s and the end of the window"
            )
        tracks[name] = track
    return tracks


# --------------------------------------------------------------------------------------- report
@dataclass(frozen=True)
class VehicleReport:
    """One vehicle's measures. Series are over its samples in the flight window [0, t_end]."""

    name: str
    t: np.ndarray  # (K,) s since t0
    tracking_error_m: np.ndarray  # (K,) |flown - planned| at t, m
    max_tracking_error_m: float
    final_goal_error_m: float  # |last sample - goal|, m
    arrival_time_s: float | None  # enters the goal tolerance for good; None if never


@dataclass(frozen=True)
class LinkReport:
    """One rod. Series at the first vehicle's sample times, the second's interpolated to them."""

    between: tuple[str, str]
    length_m: float  # nominal
    t: np.ndarray  # (K,) s since t0
    flown_length_m: np.ndarray  # (K,) |p_a - p_b|, m
    max_length_error_m: float
    max_length_error_rel: float  # of the nominal length


@dataclass(frozen=True)
class FlightReport:
    """Flown against planned. SI units, mission frame; None where a measure does not apply."""

    planned_final_time_s: float
    flight_time_s: float | None  # t0 -> every vehicle within the arrival tolerance for good
    arrival_tolerance_m: float
    max_tracking_error_m: float
    max_rod_length_error_m: float | None  # None without links
    max_rod_length_error_rel: float | None
    min_obstacle_clearance_m: float | None  # horizontal distance - keep-out; < 0 = entered
    min_separation_m: float | None  # closest approach of unlinked pairs (with separation set)
    required_separation_m: float | None
    samples: int  # telemetry samples measured (all vehicles, in the flight window)
    t_end_s: float  # last telemetry sample
    vehicles: dict[str, VehicleReport]
    links: tuple[LinkReport, ...]


def _in_window(track: FlownTrack) -> tuple[np.ndarray, np.ndarray]:
    keep = track.t >= 0.0
    return track.t[keep], track.position[keep]


def _interpolate(track: FlownTrack, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions of ``track`` at times ``t`` (linear), and which t it covers (no extrapolation)."""
    covered = (t >= track.t[0]) & (t <= track.t[-1])
    p = np.stack([np.interp(t, track.t, track.position[:, k]) for k in range(3)], axis=-1)
    return p, covered


def _paired(tracks: Mapping[str, FlownTrack], a: str, b: str):
    """t, p_a(t), p_b(t) at a's samples in the window that b's track covers."""
    t, pa = _in_window(tracks[a])
    pb, covered = _interpolate(tracks[b], t)
    return t[covered], pa[covered], pb[covered]


def _arrival_time(t: np.ndarray, distance: np.ndarray, tolerance: float) -> float | None:
    """When ``distance`` drops within ``tolerance`` for the last time and stays (linear
    interpolation of the crossing between samples); None if the last sample is outside."""
    outside = np.flatnonzero(distance > tolerance)
    if outside.size == 0:
        return float(t[0]) if t.size else None
    k = outside[-1]
    if k == t.size - 1:
        return None
    d0, d1 = distance[k], distance[k + 1]
    return float(t[k] + (t[k + 1] - t[k]) * (d0 - tolerance) / (d0 - d1))


def _vehicle_report(
    name: str, goal: np.ndarray, plan: VehicleTrajectory, track: FlownTrack, tolerance: float
) -> VehicleReport:
    t, p = _in_window(track)
    # sample() clamps to [0, final_time]: after its final time the plan holds its goal.
    error = np.linalg.norm(p - plan.sample(t).position, axis=1)
    to_goal = np.linalg.norm(p - goal, axis=1)
    return VehicleReport(
        name=name,
        t=t,
        tracking_error_m=error,
        max_tracking_error_m=float(error.max(initial=0.0)),
        final_goal_error_m=float(np.linalg.norm(track.position[-1] - goal)),
        arrival_time_s=_arrival_time(t, to_goal, tolerance),
    )


def _link_report(link, tracks: Mapping[str, FlownTrack]) -> LinkReport:
    t, pa, pb = _paired(tracks, *link.between)
    length = np.linalg.norm(pa - pb, axis=1)
    error = np.abs(length - link.length).max(initial=0.0)
    return LinkReport(tuple(link.between), link.length, t, length, float(error), float(error / link.length))


def _min_clearance(mission: Mission, tracks: Mapping[str, FlownTrack]) -> float | None:
    """Worst horizontal clearance to any keep-out (radius + margin) of vehicles (points) and
    rods (segments, clipped to each cylinder's height band), the planner's geometry."""
    if not mission.obstacles:
        return None
    worst = np.inf
    rods = [_paired(tracks, *link.between)[1:] for link in mission.links]
    for ob in mission.obstacles:
        centre = np.asarray(ob.center, float)
        for name in tracks:
            _, p = _in_window(tracks[name])
            inside = in_height_band(p[:, 2], ob.z_range)
            if inside.any():
                worst = min(
                    worst, float((np.linalg.norm(p[inside, :2] - centre, axis=1) - ob.keep_out).min())
                )
        for pa, pb in rods:
            if pa.shape[0] == 0:
                continue
            sa, sb = clip_segments_to_band(pa, pb, ob.z_range)
            if sa is not None:
                worst = min(
                    worst, float((segment_point_distance(sa[:, :2], sb[:, :2], centre) - ob.keep_out).min())
                )
    # Obstacles exist but nothing came within their height bands: clearance is unbounded.
    return worst


def _min_separation(mission: Mission, tracks: Mapping[str, FlownTrack]) -> float | None:
    if mission.separation is None:
        return None
    linked = {frozenset(link.between) for link in mission.links}
    names = [v.name for v in mission.vehicles]
    closest = []
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            if frozenset((a, b)) not in linked:
                _, pa, pb = _paired(tracks, a, b)
                closest.append(np.linalg.norm(pa - pb, axis=1).min(initial=np.inf))
    return float(min(closest)) if closest else None


def flight_report(
    mission: Mission,
    trajectories: Mapping[str, VehicleTrajectory],
    tracks: Mapping[str, FlownTrack],
    arrival_tolerance_m: float = 0.3,
) -> FlightReport:
    """Measure the flown tracks (mission frame) against the plan over the window [0, t_end].

    ``tracks`` must hold every mission vehicle. ``flight_time_s`` is when the last vehicle came
    within ``arrival_tolerance_m`` of its goal position and stayed there to the end of the data.
    """
    missing = [v.name for v in mission.vehicles if v.name not in tracks or v.name not in trajectories]
    if missing:
        raise ValueError(f"flight report: no track or plan for {', '.join(missing)}")
    vehicles = {
        v.name: _vehicle_report(
            v.name,
            np.asarray(v.goal.position, float),
            trajectories[v.name],
            tracks[v.name],
            arrival_tolerance_m,
        )
        for v in mission.vehicles
    }
    links = tuple(_link_report(link, tracks) for link in mission.links)
    arrivals = [r.arrival_time_s for r in vehicles.values()]
    arrived = [a for a in arrivals if a is not None]
    return FlightReport(
        planned_final_time_s=max(trajectories[v.name].final_time for v in mission.vehicles),
        flight_time_s=max(arrived) if len(arrived) == len(arrivals) else None,
        arrival_tolerance_m=arrival_tolerance_m,
        max_tracking_error_m=max(r.max_tracking_error_m for r in vehicles.values()),
        max_rod_length_error_m=max((r.max_length_error_m for r in links), default=None),
        max_rod_length_error_rel=max((r.max_length_error_rel for r in links), default=None),
        min_obstacle_clearance_m=_min_clearance(mission, tracks),
        min_separation_m=_min_separation(mission, tracks),
        required_separation_m=mission.separation,
        samples=sum(r.t.size for r in vehicles.values()),
        t_end_s=max(float(tracks[v.name].t[-1]) for v in mission.vehicles),
        vehicles=vehicles,
        links=links,
    )


def summary_lines(report: FlightReport) -> list[str]:
    """The report for a terminal, one measure a line, SI units, 3 decimals."""

    def opt(value: float | None, unit: str, none: str) -> str:
        return none if value is None else f"{value:.3f} {unit}"

    lines = [
        f"flight time: {opt(report.flight_time_s, 's', 'not arrived')} "
        f"(planned {report.planned_final_time_s:.3f} s; arrival within {report.arrival_tolerance_m:.3f} m)",
        f"max tracking error: {report.max_tracking_error_m:.3f} m over {report.samples} samples "
        f"to t = {report.t_end_s:.3f} s",
    ]
    for r in report.vehicles.values():
        lines.append(
            f"  {r.name}: tracking error max {r.max_tracking_error_m:.3f} m, "
            f"final goal error {r.final_goal_error_m:.3f} m, "
            f"arrived {opt(r.arrival_time_s, 's', 'never')}"
        )
    if report.links:
        error_m, error_rel = report.max_rod_length_error_m, report.max_rod_length_error_rel
        assert error_m is not None and error_rel is not None  # measured whenever there are links
        lines.append(f"max rod length error: {error_m:.3f} m ({100 * error_rel:.3f} % of length)")
        for link in report.links:
            lines.append(
                f"  {link.between[0]}-{link.between[1]}: {link.max_length_error_m:.3f} m of {link.length_m:.3f} m"
            )
    if report.min_obstacle_clearance_m is not None:
        c = report.min_obstacle_clearance_m
        lines.append(f"min obstacle clearance: {c:.3f} m" + (" (KEEP-OUT ENTERED)" if c < 0 else ""))
    if report.min_separation_m is not None:
        s, need = report.min_separation_m, report.required_separation_m
        assert need is not None  # measured only with a required separation (_min_separation)
        lines.append(
            f"min separation: {s:.3f} m (required {need:.3f} m)" + (" (VIOLATED)" if s < need else "")
        )
    return lines
