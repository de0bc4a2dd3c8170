"""`companion daemon`: run the onboard daemon until SIGINT / SIGTERM.

Exit codes: 0 stopped cleanly (and, with ``--fly``, the mission completed and landed);
1 the mission failed or was aborted; 2 bad config or mission (every problem printed as
``FILE:LINE: FIELD: REASON``).
"""

from __future__ import annotations

import logging
import sys

from companion.mission import MissionError, load_mission
from companion.stop_signal import StopSignal

from .config import load_config
from .executor import MissionState
from .service import Daemon, MissionRejected

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def run_daemon(config_path: str, fly: str | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        config = load_config(config_path)
        mission = load_mission(fly) if fly else None
    except MissionError as err:
        print(err, file=sys.stderr)
        return EXIT_BAD_INPUT
    stop = StopSignal().install()  # (not a threading.Event: see companion.stop_signal)
    try:
        daemon = Daemon(config)
    except OSError as err:  # a port in use, a serial device missing
        print(f"{config.source}: cannot open a link: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    with daemon:
        print(
            f"companion daemon: system {config.system_id} component 191, {len(config.vehicles)} vehicle(s); "
            f"tlog {daemon.tlog_path}",
            file=sys.stderr,
        )
        if mission is None:
            stop.wait()
            return EXIT_OK
        try:
            run = daemon.fly(mission)
        except MissionRejected as err:
            print(err, file=sys.stderr)
            return EXIT_FAILED
        while not stop.is_set() and not run.executor.finished.is_set():
            if run.executor.state is MissionState.COMPLETE:
                run.executor.land()  # --fly: fly it, then land (no ground station to ask)
                break
            stop.wait(0.1)
        while not stop.is_set() and not run.executor.finished.is_set():
            stop.wait(0.1)
        if stop.is_set() and not run.executor.finished.is_set():
            print("stopping: vehicles are left in their current mode (hold if airborne)", file=sys.stderr)
            run.executor.abort("daemon stopped")
            run.executor.finished.wait(1.0)
        outcome = run.executor.outcome
        ok = outcome.state is MissionState.FINISHED and not outcome.reason
        print(f"mission {mission.name}: {outcome.state.value} {outcome.reason}".strip(), file=sys.stderr)
        return EXIT_OK if ok else EXIT_FAILED
