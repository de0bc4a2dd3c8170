"""Tracking: how closely a PX4-flavored vehicle follows pos/vel/acc setpoints.

The simulator runs in lockstep (``SimFleet.advance``): the reference is evaluated on the
simulator's clock and the setpoints still travel over real loopback UDP, so the figures do
not depend on how busy the machine is (with the client's wall clock as reference, a loaded
machine turned 0.15 m of RMS error into 0.7 m).

The vehicle flies with PX4's default position-control gains and limits and the SIH
airframe (drag 1 1/s, second-order attitude response): the expected figures are those of a
stock PX4 vehicle, not of an ideal one. Reference: on a 10 m minimum-jerk move over 5 s
with pos + vel + acc setpoints at 10 Hz, PX4 v1.15 SIH lagged up to 1.54 m.
"""

from __future__ import annotations

import math

import pytest
from conftest import FAST, NAN, Lockstep, MavClient, free_port_block, throttle_telemetry

from companion.sim import SimFleet, VehicleSpec

ALT = -3.0


def min_jerk(t: float, duration: float, distance: float):
    s = min(max(t / duration, 0.0), 1.0)
    return (
        distance * (10 * s**3 - 15 * s**4 + 6 * s**5),
        distance * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration,
        distance * (60 * s - 180 * s**2 + 120 * s**3) / duration**2,
    )


def diagonal(t: float):
    """A 12 m diagonal rest-to-rest minimum-jerk move in 5 s with a 1 m climb (peak
    3.8 m/s, 2.8 m/s^2: tilt ~16 deg of 45 plus what the drag needs)."""
    d = (9.0, 7.9, -1.0)
    shape, dshape, ddshape = min_jerk(t, 5.0, 1.0)
    pos = tuple(k * shape + o for k, o in zip(d, (0.0, 0.0, ALT)))
    return pos, tuple(k * dshape for k in d), tuple(k * ddshape for k in d)


@pytest.fixture
def two_px4():
    base = free_port_block(2)
    fleet = SimFleet(
        [VehicleSpec(flavor="px4", params=FAST), VehicleSpec(flavor="px4", params=FAST)], api_port_base=base
    )
    clients = [MavClient(base + i, target_system=i + 1) for i in range(2)]
    fleet.advance(1.0)
    for c in clients:
        c.heartbeat()
    lss = [Lockstep(fleet, c) for c in clients]
    for ls in lss:
        throttle_telemetry(ls)
    yield fleet, lss
    for c in clients:
        c.close()
    fleet.stop()


def _offboard_at(lss, position, settle: float = 3.0) -> None:
    """OFFBOARD on one setpoint at ``position`` (re-sent at 20 Hz), settled there."""
    for ls in lss:
        ls.client.set_position_target(position, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw=0.0)
        assert ls.set_mode("OFFBOARD") == 0
    fleet = lss[0].fleet
    for _ in range(round(settle / 0.05)):
        for ls in lss:
            ls.client.set_position_target(position, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw=0.0)
        fleet.advance(0.05)
        for ls in lss:
            ls.sync()
    for i, _ in enumerate(lss):
        s = fleet.truth(i)
        assert s.mode == "OFFBOARD"
        assert math.dist(s.position, position) < 0.15 and math.hypot(*s.velocity) < 0.05


def _fly(fleet, lss, senders, reference, duration: float, rate_hz: float, settle: float):
    """Stream ``reference`` (sim clock) at ``rate_hz`` through each sender (a function
    (lockstep, pos, vel, acc)); sample every vehicle's true position against the reference
    at every physics step. Returns {vehicle: [(t, error vector)]}."""
    t0 = fleet.sim_time
    errors = {i: [] for i in range(len(senders))}
    steps_per_setpoint = round(1.0 / (rate_hz * fleet.dt))
    while fleet.sim_time - t0 <= duration + settle:
        pos, vel, acc = reference(fleet.sim_time - t0)
        for send in senders:
            send(pos, vel, acc)
        for _ in range(steps_per_setpoint):
            fleet.advance(fleet.dt)
            ref, _, _ = reference(fleet.sim_time - t0)
            for i in errors:
                p = fleet.truth(i).position
                errors[i].append((fleet.sim_time - t0, [r - x for r, x in zip(ref, p)]))
        for ls in lss:
            ls.sync()
    return errors


def _rms(samples, until: float) -> float:
    errs = [math.hypot(*e) for t, e in samples if t <= until]
    return math.sqrt(sum(e * e for e in errs) / len(errs))


@pytest.mark.timeout(60)
def test_acceleration_feedforward_reduces_the_tracking_error(two_px4):
    fleet, (a, b) = two_px4
    for ls in (a, b):
        ls.takeoff_px4(3.0)
    p0, _, _ = diagonal(0.0)
    _offboard_at((a, b), p0, settle=8.0)

    def with_ff(pos, vel, acc):
        a.client.set_position_target(pos, vel, acc, yaw=0.0)

    def without_ff(pos, vel, acc):
        b.client.set_position_target(pos, vel, (NAN, NAN, NAN), yaw=0.0)

    errors = _fly(fleet, (a, b), [with_ff, without_ff], diagonal, 5.0, 50.0, settle=12.0)
    rms = {i: _rms(e, 5.0) for i, e in errors.items()}
    print(f"RMS tracking error over the move: with acc feed-forward {rms[0]:.3f} m, without {rms[1]:.3f} m")
    # PX4 defaults (MPC_XY_P 0.95, MPC_XY_VEL_P_ACC 1.8 ...) on SIH's draggy airframe (drag
    # 1 1/s: 3.8 m/s^2 at peak speed, which no feed-forward carries): a stock vehicle is
    # most of a metre behind on this move, not centimetres ...
    assert 0.4 < rms[0] < 1.5
    # ... and the acceleration feed-forward still takes a good share off it.
    assert rms[1] > 1.2 * rms[0] and rms[1] - rms[0] > 0.2
    goal, _, _ = diagonal(10.0)
    for i in (0, 1):
        assert math.dist(fleet.truth(i).position, goal) < 0.3


@pytest.mark.timeout(60)
def test_min_jerk_10m_at_10hz_lags_like_px4_sih(lockstep):
    # The issue-7 replay: 10 m north in 5 s, pos + vel + acc at 10 Hz. PX4 v1.15 SIH: up to
    # 1.54 m behind. The model reproduces the lag from PX4's gains, SIH's airframe and the
    # 10 Hz zero-order hold, not from a fitted constant: a band, not the number.
    ls = lockstep([VehicleSpec(flavor="px4", params=FAST)])
    ls.takeoff_px4(3.0)
    start = (0.0, 0.0, -3.0)
    _offboard_at([ls], start, settle=4.0)

    def north(t):
        p, v, a = min_jerk(t, 5.0, 10.0)
        return (start[0] + p, start[1], start[2]), (v, 0.0, 0.0), (a, 0.0, 0.0)

    def send(pos, vel, acc):
        ls.client.set_position_target(pos, vel, acc, yaw=0.0)

    errors = _fly(ls.fleet, [ls], [send], north, 5.0, 10.0, settle=12.0)[0]
    lag = [e[0] for t, e in errors]
    during = [e[0] for t, e in errors if t <= 5.0]
    end = next(e[0] for t, e in errors if t >= 5.0)
    after = [e[0] for t, e in errors if t > 5.0]
    print(
        f"10 Hz min-jerk 10 m/5 s: max lag {max(during):.2f} m, at t=5 s {end:.2f} m, "
        f"overshoot after {-min(after):.2f} m, final {lag[-1]:.2f} m"
    )
    assert 1.0 < max(during) < 2.2
    # The velocity integrator, wound up against the drag, carries it past the goal (SIH
    # ended 0.66 m off) ...
    assert abs(end) < 1.0 and 0.2 < -min(after) < 1.0
    assert abs(lag[-1]) < 0.2  # ... and it converges on the goal eventually
