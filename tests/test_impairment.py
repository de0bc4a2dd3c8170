"""DelayLine applies each impairment as specified: measured shares and delays, seeded."""

import random

import pytest

from companion.mavlink.impairment import DelayLine, Impairment

N = 20000


def _run(imp: Impairment, seed: int = 1, period: float = 0.001):
    line = DelayLine(imp, random.Random(seed))
    out = []  # (item, release time)
    for k in range(N):
        now = k * period
        passed = line.push(k, now)
        if passed is not None:
            out.append((passed, now))
        out += [(item, now) for item in line.pop_due(now)]
    out += [(item, 1e9) for item in line.pop_due(1e9)]
    return line, out


def test_no_impairment_passes_everything_at_once_in_order():
    line, out = _run(Impairment())
    assert [item for item, _ in out] == list(range(N))
    assert len(line) == 0


def test_loss_share():
    line, out = _run(Impairment(loss=0.3))
    assert abs(line.dropped / N - 0.3) < 0.015
    assert len(out) == N - line.dropped


def test_latency_delays_every_item():
    _, out = _run(Impairment(latency=0.2))
    assert all(abs(t - item * 0.001 - 0.2) <= 0.0011 for item, t in out if t < 1e9)
    assert [item for item, _ in out] == list(range(N))


def test_jitter_reorders():
    _, out = _run(Impairment(latency=0.05, jitter=0.01))
    items = [item for item, _ in out]
    assert sorted(items) == list(range(N))
    assert items != list(range(N))


def test_duplicate_share_and_copies():
    line, out = _run(Impairment(duplicate=0.1))
    assert abs(line.duplicated / N - 0.1) < 0.01
    assert len(out) == N + line.duplicated
    counts = {}
    for item, _ in out:
        counts[item] = counts.get(item, 0) + 1
    assert set(counts.values()) == {1, 2}


def test_reorder_lets_later_items_overtake():
    line, out = _run(Impairment(reorder=0.05, reorder_delay=0.02))
    assert abs(line.reordered / N - 0.05) < 0.01
    items = [item for item, _ in out]
    overtaken = sum(1 for a, b in zip(items, items[1:]) if b < a)
    assert overtaken >= 0.8 * line.reordered


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(loss=1.5),
        dict(duplicate=-0.1),
        dict(reorder=float("nan")),
        dict(latency=-1.0),
        dict(jitter=float("inf")),
    ],
)
def test_out_of_range_refused(kwargs):
    with pytest.raises(ValueError):
        Impairment(**kwargs)
