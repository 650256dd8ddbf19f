"""`mecanum-ftc robot` and `mecanum-ftc drive` (`diagrams.hardware`).

- ``robot SCENARIO --lcm-url URL --out DIR [--duration S]``: the simulated
  base as hardware, real time from the first command it receives (the
  scenario's clock, its fault times, starts then); ends at --duration, Ctrl-C or SIGTERM (then
  it brakes the base to rest first). Writes what `simulate` writes (from
  the plant's logs) plus, in summary.json, ``watchdog_stops`` and ``link``.
- ``drive SCENARIO --lcm-url URL --out DIR [--duration S]``: the controller
  process, real time; ends at --duration, at rest at the goal (the
  scenario's stop_at_rest_s) or Ctrl-C/SIGTERM (then it sends MODE_STOP
  first). Writes what `simulate` writes (from its measured signals) plus
  ``link`` (latency, gaps, drops per channel).
"""

import contextlib
import json
import os
import signal
import sys

from diagrams.interrupt import stop_on_sigint


def add_parsers(sub, parents=()):
    for name, text in (
        ("robot", "run the simulated base as a robot on LCM (real time)"),
        ("drive", "run the controller against a robot on LCM (real time)"),
    ):
        p = sub.add_parser(name, parents=list(parents), help=text)
        p.add_argument("scenario", help="scenario YAML file, or a shipped name")
        p.add_argument(
            "--lcm-url",
            required=True,
            metavar="URL",
            help="LCM URL, e.g. udpm://239.255.76.67:7667?ttl=0 (ttl=0: this "
            "machine only) or memq:// (nothing leaves the process)",
        )
        p.add_argument("--out", required=True, metavar="DIR", help="output folder")
        p.add_argument(
            "--duration",
            type=float,
            metavar="S",
            help="seconds to run (default: the scenario's duration_s)",
        )
        p.add_argument(
            "--realtime-rate",
            type=float,
            default=1.0,
            metavar="R",
            help="pace (default 1: real time)",
        )
        p.add_argument("--quiet", action="store_true", help="print only the JSON")
        p.set_defaults(func=run_robot_command if name == "robot" else run_drive_command)


@contextlib.contextmanager
def _stop_on_signals(quiet):
    """Ctrl-C (first: stop; second: quit) and SIGTERM (stop)."""
    with stop_on_sigint("stopping the base", quiet=quiet) as stop:

        def term(signum, frame):
            stop.requested = True

        previous = signal.signal(signal.SIGTERM, term)
        try:
            yield stop
        finally:
            signal.signal(signal.SIGTERM, previous)


def _write(args, scenario, run):
    from diagrams.output import output_directory, write_json
    from diagrams.report import LINK, write_scenario_run

    with output_directory(args.out, args.overwrite) as tmp:
        # link.json first: the report merges it into summary.json.
        write_json(os.path.join(tmp, LINK), {"ended": run.ended, **run.extra})
        return write_scenario_run(tmp, scenario, run.logs)


def _scenario(args):
    from diagrams.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        if not args.duration > 0:
            raise ValueError("--duration: must be > 0")
        scenario.duration_s = args.duration
    scenario.validate()
    return scenario


def _check_url(url: str):
    if not (url.startswith("memq://") or url.startswith("udpm://")):
        raise ValueError(f"--lcm-url {url}: must be memq:// or udpm://...")


def _run_side(args, runner) -> int:
    """One side of the link (`run_robot` or `run_drive`) on the scenario of
    `args`, to its end or a stop signal, its outputs written to --out."""
    _check_url(args.lcm_url)
    scenario = _scenario(args)
    with _stop_on_signals(args.quiet) as stop:
        run = runner(
            scenario,
            args.lcm_url,
            scenario.duration_s,
            stop,
            args.realtime_rate,
            announce=None
            if args.quiet
            else lambda line: print(line, file=sys.stderr, flush=True),
        )
    summary = _write(args, scenario, run)
    print(json.dumps({"out": args.out, **summary}, indent=2, default=str))
    return 0


def run_robot_command(args) -> int:
    from diagrams.hardware import run_robot

    return _run_side(args, run_robot)


def run_drive_command(args) -> int:
    from diagrams.hardware import run_drive

    return _run_side(args, run_drive)
