"""Post-flight analysis from a synthetic .tlog: frames, tracking, rods, clearance, timing.

Three vehicles fly hand-made bang-bang plans 8 m north (A = 2 m/s^2, T = 4 s): alpha and
bravo carry a 2 m rod, charlie flies unlinked 3 m east of bravo (separation 1 m). Each reports
LOCAL_POSITION_NED at 30 Hz in its own local frame; alpha and bravo's origins (GPS_GLOBAL_ORIGIN
in the log) are ~6 m and ~600 m from the mission origin, charlie's is passed in. Injected:
alpha flies 0.2 m north of its plan after t = 1 s; charlie jumps 1 m east for t in [5, 5.5];
bravo hovers 0.5 m off before t0; every vehicle "lands" after t_end. The log also holds
multi-packet records, signed packets, a corrupt packet, duplicates, a MAVLink 1 packet, garbage
bytes, a torn tail, and messages from component 191 and other systems that must be ignored.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.daemon.flight_report import FlownTrack, flight_report, read_tracks, summary_lines
from companion.mission.frames import geodetic_to_ned, ned_offset, ned_to_geodetic
from companion.mission.model import Cylinder, GeoPoint, Link
from companion.plan.trajectory import VehicleTrajectory
from companion.scvx.problems.trajectory import G_NED
from tests.helpers import ORIGIN, mission, vehicle

T_PLAN, DIST = 4.0, 8.0
T0_US = 1_700_000_000_000_000  # the mission's t0, unix microseconds
T0 = T0_US * 1e-6
T_END = 6.5  # s after t0: the analysis window's end; vehicles "land" after it
DT_US = 33_333  # ~30 Hz
OFFSET_NORTH = 0.2  # alpha's injected error after t = 1 s, m
SYS = {"alpha": 1, "bravo": 2, "charlie": 3}
# Origins on the degE7 / mm grid GPS_GLOBAL_ORIGIN carries, so the log states them exactly.
E7 = {"alpha": (473977460, 85456000, 488500), "bravo": (473974420, 85535940, 470000)}
ORIGINS = {n: GeoPoint(lat / 1e7, lon / 1e7, alt / 1000.0) for n, (lat, lon, alt) in E7.items()}
ORIGINS["charlie"] = GeoPoint(47.3981, 8.5452, 490.3)
EAST = {"alpha": -1.0, "bravo": 1.0, "charlie": 4.0}
PILLAR = Cylinder((10.0, 0.0), radius=0.5, margin=0.2)  # beyond the goals: the rod comes closest
LOW_PILLAR = Cylinder((4.0, 0.0), radius=0.5, z_range=(-1.5, 0.0))  # on the path, below the flight


def bang_bang(name: str, east: float, nodes: int = 21) -> VehicleTrajectory:
    """Straight north at z = -3: +A for T/2 then -A, integrated with the planner's exact law."""
    t = np.linspace(0.0, T_PLAN, nodes)
    dt = t[1] - t[0]
    A = 4 * DIST / T_PLAN**2
    acc = np.zeros((nodes, 3))
    half = (nodes - 1) // 2
    acc[1 : half + 1, 0], acc[half + 1 :, 0] = A, -A
    acc[0] = acc[1]
    p, v = np.zeros((nodes, 3)), np.zeros((nodes, 3))
    p[0] = (0.0, east, -3.0)
    for i in range(1, nodes):
        p[i] = p[i - 1] + v[i - 1] * dt + acc[i] * dt * dt / 2
        v[i] = v[i - 1] + acc[i] * dt
    return VehicleTrajectory(name, t, p, v, acc - G_NED)


def _mission():
    vs = [vehicle(n, (0, e, -3), (DIST, e, -3)) for n, e in EAST.items()]
    return mission(vs, links=[Link(("alpha", "bravo"), 2.0)], obstacles=[PILLAR, LOW_PILLAR], separation=1.0)


MISSION = _mission()
PLANS = {n: bang_bang(n, e) for n, e in EAST.items()}


def truth(name: str, t: float):
    """What a vehicle really did at t (s since t0): mission-frame position and velocity."""
    s = PLANS[name].sample([max(t, 0.0)])
    p, v = s.position[0].copy(), s.velocity[0].copy()
    if name == "alpha" and t > 1.0:
        p[0] += OFFSET_NORTH
    if name == "bravo" and t < 0.0:
        p[1] += 0.5  # off station before the start: must not count
    if name == "charlie" and 5.0 <= t <= 5.5:
        p[1] += 1.0
    if t > T_END:
        p[2] = 0.0  # landed: outside the window
    return p, v


def to_local(name: str, p: np.ndarray) -> np.ndarray:
    """Mission frame -> the vehicle's local frame through latitude/longitude (independent of
    the reader's mission_to_vehicle_ned)."""
    return geodetic_to_ned(ned_to_geodetic(p, ORIGIN), ORIGINS[name])


def lpn(name: str, t: float, boot_ms: int):
    p, v = truth(name, t)
    q = to_local(name, p)
    w = to_local(name, p + v) - q  # the frame map is affine: this is the rotated velocity
    return mav.MAVLink_local_position_ned_message(boot_ms, *q, *w)


def origin_msg(lat, lon, alt):
    return mav.MAVLink_gps_global_origin_message(lat, lon, alt, 0)


class Log:
    def __init__(self):
        self.buf = bytearray()
        self.senders = {}

    def sender(self, sid: int, cid: int, signed: bool = False) -> mav.MAVLink:
        key = (sid, cid)
        if key not in self.senders:
            m = mav.MAVLink(None, srcSystem=sid, srcComponent=cid)
            if signed:
                m.signing.secret_key, m.signing.link_id = bytes(range(32)), 1
                m.signing.timestamp, m.signing.sign_outgoing = 1, True
            self.senders[key] = m
        return self.senders[key]

    def record(self, usec: int, *packets: bytes) -> None:
        self.buf += struct.pack(">Q", usec) + b"".join(packets)


def build_tlog(path) -> dict:
    log = Log()
    a, b, c = log.sender(1, 1), log.sender(2, 1), log.sender(3, 1, signed=True)  # the autopilots
    daemon = log.sender(1, 191)
    gcs, stranger = log.sender(255, 190), log.sender(7, 1)
    # Origins: bravo's last one before t0 counts; the daemon's (component 191) never does.
    log.record(T0_US - 9_000_000, origin_msg(473000000, 85000000, 400000).pack(b))
    log.record(T0_US - 8_000_000, origin_msg(*E7["alpha"]).pack(a), origin_msg(*E7["bravo"]).pack(b))
    log.record(T0_US - 8_000_000, origin_msg(473000000, 85000000, 400000).pack(daemon))
    log.record(T0_US - 7_000_000, origin_msg(474000000, 86000000, 0).pack(log.sender(3, 191)))
    log.record(T0_US + 2_000_000, origin_msg(473000000, 85000000, 400000).pack(b))
    log.record(
        T0_US - 7_000_000, mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(gcs, force_mavlink1=True)
    )
    counts = dict.fromkeys(SYS, 0)
    for k in range(-180, 226):  # t = -6.0 s .. 7.5 s
        usec = T0_US + k * DT_US
        t = k * DT_US * 1e-6
        boot = 100_000 + k * 33
        pa, pb = lpn("alpha", t, boot).pack(a), lpn("bravo", t, boot).pack(b)
        noise = [
            mav.MAVLink_local_position_ned_message(boot, 999.0, 999.0, 999.0, 0, 0, 0).pack(s)
            for s in (daemon, gcs, stranger)
        ]
        att = mav.MAVLink_attitude_message(boot, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(a)
        if k % 2 == 0:  # one record, many packets (a batched datagram)
            log.record(usec, pa, att, noise[0], pb)
        else:
            log.record(usec, pa)
            log.record(usec, pb)
            log.record(usec, *noise[1:])
        if k % 7 == 0:
            log.record(usec, pa)  # the same packet recorded twice (two links)
        if k % 11 == 0:
            bad = bytearray(lpn("alpha", t, boot + 1).pack(a))
            bad[12] ^= 0xFF  # corrupt payload: fails its checksum
            log.record(usec, bytes(bad))
            log.buf += b"\xaa\x55\x13"  # garbage between records
        log.record(usec + 10_000, lpn("charlie", t + 0.01, boot).pack(c))  # signed, another phase
        for name, tt in (("alpha", t), ("bravo", t), ("charlie", t + 0.01)):
            counts[name] += -5.0 <= tt <= T_END
    torn = lpn("alpha", 8.0, 999_999).pack(a)
    log.record(T0_US + 8_000_000, torn[: len(torn) // 2])  # the log's tail, cut mid-packet
    path.write_bytes(bytes(log.buf))
    return counts


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    path = tmp_path_factory.mktemp("tlog") / "flight.tlog"
    counts = build_tlog(path)
    tracks = read_tracks(
        path, SYS, ORIGIN, T0, origins={"charlie": ORIGINS["charlie"]}, t_end_unix=T0 + T_END
    )
    return path, counts, tracks


@pytest.fixture(scope="module")
def report(flown):
    return flight_report(MISSION, PLANS, flown[2])


def test_tracks_land_in_the_mission_frame(flown):
    _, counts, tracks = flown
    assert set(tracks) == set(SYS)
    for name, tr in tracks.items():
        assert isinstance(tr, FlownTrack) and tr.name == name
        # every sample in the window, none lost to multi-packet records, none duplicated
        assert tr.t.size == counts[name]
        assert tr.t[0] >= -5.0 and tr.t[-1] <= T_END and np.all(np.diff(tr.t) > 0)
        expected = np.array([truth(name, t)[0] for t in tr.t])
        velocity = np.array([truth(name, t)[1] for t in tr.t])
        assert np.abs(tr.position - expected).max() < 2e-4  # float32 telemetry at 600 m: ~3e-5
        assert np.abs(tr.velocity - velocity).max() < 1e-5
    # bravo's origin is ~600 m away: adding the origin offset without the tangent-plane rotation
    # (~0.1 mrad) would put its samples centimetres off, so the check above sees the rotation.
    p = np.array([DIST, EAST["bravo"], -3.0])
    naive = to_local("bravo", p) + ned_offset(ORIGINS["bravo"], ORIGIN)
    assert np.linalg.norm(geodetic_to_ned(ORIGINS["bravo"], ORIGIN)[:2]) > 550
    assert np.abs(naive - p).max() > 0.01


def test_tracking_and_goal_errors(report):
    r = report.vehicles
    assert r["alpha"].max_tracking_error_m == pytest.approx(OFFSET_NORTH, abs=1e-4)
    assert r["bravo"].max_tracking_error_m < 1e-4  # its off-station hover was before t0
    assert r["charlie"].max_tracking_error_m == pytest.approx(1.0, abs=1e-4)
    assert report.max_tracking_error_m == pytest.approx(1.0, abs=1e-4)
    # alpha's error series: 0 until t = 1 s, the offset after (holding the goal after T_PLAN)
    e, t = r["alpha"].tracking_error_m, r["alpha"].t
    assert np.abs(e[t < 1.0]).max() < 1e-4 and np.abs(e[t > 1.0] - OFFSET_NORTH).max() < 1e-4
    assert r["alpha"].final_goal_error_m == pytest.approx(OFFSET_NORTH, abs=1e-4)  # landing excluded
    assert r["bravo"].final_goal_error_m < 1e-4 and r["charlie"].final_goal_error_m < 1e-4
    assert report.planned_final_time_s == pytest.approx(T_PLAN)
    assert report.samples == sum(int((v.t >= 0).sum()) for v in r.values())


def test_rod_length_error(report):
    expected = np.hypot(2.0, OFFSET_NORTH) - 2.0  # alpha 0.2 m north of a 2 m east-west rod
    assert report.max_rod_length_error_m == pytest.approx(expected, abs=1e-4)
    assert report.max_rod_length_error_rel == pytest.approx(expected / 2.0, abs=5e-5)
    (link,) = report.links
    assert link.between == ("alpha", "bravo") and link.length_m == 2.0
    assert np.abs(link.flown_length_m[link.t < 1.0] - 2.0).max() < 1e-4


def test_obstacle_clearance_and_separation(report):
    # Closest approach: the tilted rod at the goal, alpha (8.2, -1) - bravo (8, 1), to the pillar
    # at (10, 0): line distance |(b-a) x (c-a)| / |b-a| = 3.8 / sqrt(4.04), the foot inside the
    # segment; keep-out 0.7. The low pillar on the path is below the flight (z_range) and the
    # rod's landed samples are past t_end: neither counts.
    assert report.min_obstacle_clearance_m == pytest.approx(3.8 / np.sqrt(4.04) - 0.7, abs=1e-4)
    assert report.min_separation_m == pytest.approx(3.0, abs=1e-4)  # bravo-charlie; alpha-bravo linked
    assert report.required_separation_m == 1.0


def test_flight_time(report):
    dt = DT_US * 1e-6
    # bravo: 8 - n(t) = (T - t)^2 <= 0.3; alpha (0.2 m ahead): (T - t)^2 <= 0.5
    assert report.vehicles["bravo"].arrival_time_s == pytest.approx(T_PLAN - np.sqrt(0.3), abs=2e-3)
    assert report.vehicles["alpha"].arrival_time_s == pytest.approx(T_PLAN - np.sqrt(0.5), abs=2e-3)
    # charlie arrived, then left (the jump) and came back: the flight ends after the jump
    assert 5.5 - dt < report.flight_time_s <= 5.5 + dt + 0.01
    assert report.flight_time_s == report.vehicles["charlie"].arrival_time_s


def test_never_arrived(flown):
    r = flight_report(MISSION, PLANS, flown[2], arrival_tolerance_m=0.1)  # alpha stays 0.2 m off
    assert r.flight_time_s is None and r.vehicles["alpha"].arrival_time_s is None
    assert r.vehicles["bravo"].arrival_time_s is not None


def test_summary_lines(report):
    text = "\n".join(summary_lines(report))
    assert "flight time: 5.5" in text and "(planned 4.000 s" in text
    assert "max tracking error: 1.000 m" in text
    assert f"max rod length error: {np.hypot(2.0, 0.2) - 2:.3f} m" in text
    assert "min separation: 3.000 m (required 1.000 m)" in text
    assert "min obstacle clearance: 1.191 m" in text


def test_missing_origin_is_a_clear_error(flown):
    path = flown[0]
    # charlie's only GPS_GLOBAL_ORIGIN came from component 191, which is not its autopilot
    with pytest.raises(ValueError, match=r"'charlie' \(system 3\).*GPS_GLOBAL_ORIGIN"):
        read_tracks(path, SYS, ORIGIN, T0)
    # only origins sent before t0 count (bravo's first came 9 s before the fixture's t0)
    with pytest.raises(ValueError, match="'bravo'"):
        read_tracks(path, {"bravo": 2}, ORIGIN, T0 - 9.5)


def test_vehicle_without_samples_is_a_clear_error(flown):
    with pytest.raises(ValueError, match=r"'ghost' \(system 9\).*LOCAL_POSITION_NED"):
        read_tracks(flown[0], {"ghost": 9}, ORIGIN, T0, origins={"ghost": ORIGIN})


def test_flight_plots_are_written(tmp_path, flown, report):
    from companion.plots import write_flight_plots

    written = write_flight_plots(MISSION, PLANS, flown[2], report, tmp_path)
    assert sorted(p.name for p in written) == ["flight_xy.png", "rod_length.png", "tracking_error.png"]
    assert all(p.stat().st_size > 10_000 for p in written)
    # without links there is no rod-length figure
    solo = mission([MISSION.vehicle("charlie")], obstacles=[PILLAR])
    tracks = {"charlie": flown[2]["charlie"]}
    r = flight_report(solo, {"charlie": PLANS["charlie"]}, tracks)
    names = [
        p.name for p in write_flight_plots(solo, {"charlie": PLANS["charlie"]}, tracks, r, tmp_path / "solo")
    ]
    assert names == ["flight_xy.png", "tracking_error.png"]
