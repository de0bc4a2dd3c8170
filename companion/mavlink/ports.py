"""Free loopback UDP ports, for the demo, benchmarks and tests that run vehicles on this host."""

from __future__ import annotations

import random
import socket


def free_udp_ports(count: int = 1, host: str = "127.0.0.1") -> int:
    """The first of ``count`` consecutive UDP ports on ``host`` that are free right now
    (random, above 20000: clear of PX4 SITL's 14540/14550 and of ephemeral ranges' low end)."""
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 60000 - count)
        socks = []
        try:
            for port in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind((host, port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no block of {count} free UDP ports on {host}")
