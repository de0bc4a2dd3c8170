"""Free loopback UDP ports, for the demo, benchmarks and tests that run vehicles on this host."""

from __future__ import annotations

import random
import socket
from pathlib import Path

#: Ports are drawn from here up to the kernel's ephemeral range: clear of PX4 SITL's 14540/14550.
LOWEST_PORT = 20000
#: Linux's default ephemeral range starts here (ip_local_port_range), where it cannot be read.
EPHEMERAL_START = 32768


def _ephemeral_start() -> int:
    """The first port the kernel hands out to sockets bound to port 0 (or never bound)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return EPHEMERAL_START


def free_udp_ports(count: int = 1, host: str = "127.0.0.1") -> int:
    """The first of ``count`` consecutive UDP ports on ``host`` that are free right now.

    Random, from LOWEST_PORT up to the kernel's ephemeral range. A port is only free until
    someone binds it, and every socket the caller opens meanwhile without a port of its own (a
    vehicle's sender, a client) takes one from the ephemeral range. A port drawn from there
    could be taken that way before its owner binds it, and was: "Address already in use" in
    one CI run in a few hundred."""
    rng = random.Random()
    top = max(_ephemeral_start(), LOWEST_PORT + 1000)
    for _ in range(200):
        base = rng.randrange(LOWEST_PORT, top - count)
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
