"""The `companion` console script.

Exit codes: 0 success; 1 the mission or plan failed (reason printed); 2 bad usage or bad input.
`plan` and `validate` never show a traceback for any input: bad input is exit 2 with the
loader's FILE:LINE: FIELD: REASON lines, and an unexpected exception while planning a valid
mission is one "internal error: planning: ..." line and exit 1 (set COMPANION_DEBUG=1 to get the
traceback instead).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2
DEBUG_ENV = "COMPANION_DEBUG"


def _printable(text: str) -> str:
    from companion.mission.errors import printable

    return printable(text)


def _internal_error(what: str, exc: BaseException) -> int:
    """One line for an exception that is a bug, not the user's input: the user gets the reason
    and the exit code, a developer re-runs with COMPANION_DEBUG=1 for the traceback."""
    if os.environ.get(DEBUG_ENV):
        raise exc
    message = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    message = message[:300] + ("..." if len(message) > 300 else "")
    print(
        _printable(
            f"internal error: {what}: {type(exc).__name__}"
            + (f": {message}" if message else "")
            + f" (set {DEBUG_ENV}=1 for the traceback)"
        ),
        file=sys.stderr,
    )
    return EXIT_FAILED


def _progress(group: str, rec, cost_si: float) -> None:
    verdict = "accepted" if rec.accepted else "rejected"
    rho = "   -  " if rec.rho != rec.rho else f"{rec.rho:6.2f}"
    print(
        f"[{group}] iter {rec.iteration:3d}  cost {cost_si:9.4f}  virtual {rec.virtual_control:8.2e}  "
        f"radius {rec.trust_region:8.3g}  rho {rho}  {verdict}  ({rec.wall_time_s * 1e3:.0f} ms)",
        file=sys.stderr,
        flush=True,
    )


def _load(path: str):
    from companion.mission import MissionError, load_mission

    try:
        return load_mission(path), None
    except MissionError as err:
        return None, str(err)  # already one escaped line per problem


def cmd_validate(args: argparse.Namespace) -> int:
    try:
        mission, error = _load(args.mission)
    except Exception as exc:  # a loader bug: never a traceback for an input  # noqa: BLE001
        return _internal_error("validating the mission", exc)
    if error:
        print(error, file=sys.stderr)
        return EXIT_BAD_INPUT
    links = f", {len(mission.links)} rod(s)" if mission.links else ""
    obstacles = f", {len(mission.obstacles)} obstacle(s)" if mission.obstacles else ""
    print(
        _printable(
            f"{args.mission}: ok — mission '{mission.name}', "
            f"{len(mission.vehicles)} vehicle(s){links}{obstacles}"
        )
    )
    return EXIT_OK


def cmd_plan(args: argparse.Namespace) -> int:
    try:
        mission, error = _load(args.mission)
    except Exception as exc:  # noqa: BLE001
        return _internal_error("validating the mission", exc)
    if error:
        print(error, file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return _plan(args, mission)
    except MemoryError as exc:  # the limits in mission/load.py should make this unreachable
        return _internal_error("planning (out of memory)", exc)
    except Exception as exc:  # noqa: BLE001 - a planner bug on a valid mission
        return _internal_error("planning", exc)


def _plan(args: argparse.Namespace, mission) -> int:
    from companion.plan.output import plan_to_json
    from companion.plan.planner import plan_mission

    plan = plan_mission(mission, on_iteration=None if args.quiet else _progress)
    text = plan_to_json(plan)
    if args.out:
        try:
            Path(args.out).write_text(text + "\n")
        except OSError as err:
            print(_printable(f"{args.out}: cannot write the plan: {err.strerror or err}"), file=sys.stderr)
            return EXIT_BAD_INPUT
    if args.plots:
        from companion.plots import write_plots

        try:
            for path in write_plots(plan, mission, args.plots):
                print(_printable(f"wrote {path}"), file=sys.stderr)
        except OSError as err:
            print(_printable(f"{args.plots}: cannot write plots: {err}"), file=sys.stderr)
            return EXIT_BAD_INPUT
    margins = plan.verification.margins
    summary = (
        f"{mission.name}: final time {plan.final_time:.3f} s, {plan.iterations} SCvx iterations, "
        f"plan time {plan.plan_time_s * 1e3:.0f} ms, converged={plan.converged}, feasible={plan.feasible}"
    )
    if "rod_length_error_dense_m" in margins:
        summary += f", max rod-length error {margins['rod_length_error_dense_m']:.2e} m"
    print(summary, file=sys.stderr)
    if not args.out:
        print(text)
    if not plan.feasible:
        for reason in plan.reasons or ["not feasible"]:
            print(_printable(f"plan failed: {reason}"), file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def cmd_daemon(args: argparse.Namespace) -> int:
    from companion.daemon.run import run_daemon

    return run_daemon(args.config, args.fly)


def cmd_upload(argv: list[str]) -> int:
    from companion.upload import main as upload_main

    return upload_main(argv)


def cmd_demo(argv: list[str]) -> int:
    from companion.demo import main as demo_main

    return demo_main(argv)


def cmd_sim(argv: list[str]) -> int:
    from companion.sim.cli import main as sim_main

    return sim_main(argv)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("plan", help="plan a mission offline (no vehicles)")
    p.add_argument("mission", help="mission YAML file")
    p.add_argument("--out", help="write the plan JSON here (default: stdout)")
    p.add_argument("--plots", metavar="DIR", help="write PNG figures into DIR")
    p.add_argument("--quiet", action="store_true", help="no per-iteration progress on stderr")
    p.set_defaults(func=cmd_plan)
    v = sub.add_parser("validate", help="check a mission file")
    v.add_argument("mission", help="mission YAML file")
    v.set_defaults(func=cmd_validate)
    d = sub.add_parser("daemon", help="the onboard daemon: connect to the vehicles, plan and fly missions")
    d.add_argument("--config", default="companion.yaml", help="daemon config (default: %(default)s)")
    d.add_argument(
        "--fly", metavar="MISSION.yaml", help="plan and fly this mission as soon as the vehicles are ready"
    )
    d.set_defaults(func=cmd_daemon)
    sub.add_parser(
        "demo",
        help="fly the demo mission on simulated vehicles (see `companion demo --help`)",
        add_help=False,
    )
    sub.add_parser(
        "upload",
        help="upload a mission to the daemon, optionally start it (see `companion upload --help`)",
        add_help=False,
    )
    sub.add_parser("sim", help="run simulated vehicles (see `companion sim --help`)", add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "sim":
        return cmd_sim(argv[1:])
    if argv and argv[0] == "demo":
        return cmd_demo(argv[1:])
    if argv and argv[0] == "upload":
        return cmd_upload(argv[1:])
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
