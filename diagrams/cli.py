"""The `mecanum-ftc` command line (also `python -m diagrams`).

- A user's error (a bad option, scenario or parameter file, an --out that
  cannot be written) is one line on stderr that names the option, file or
  field and what is allowed; exit status 2, nothing written, checked before
  anything is simulated. `--debug` adds the traceback.
- Result folders follow `diagrams.output`: an existing non-empty --out is
  refused without --overwrite, and is replaced only by complete results.
- Ctrl-C (`diagrams.interrupt`): the first stops the simulation (or the
  diagnosis batch, after its current run; the fault matrix, within its
  current case, which is left out) and writes what exists, marked
  "interrupted"; a second quits at once. Exit status 130 either way.
"""

import argparse
import json
import math
import os
import sys
import traceback

from diagrams.interrupt import EXIT_INTERRUPTED, stop_on_sigint
from diagrams.output import check_output_directory, check_writable_directory

EXIT_USER_ERROR = 2


# ------------------------------------------------------------------ commands
def _cmd_plant(args) -> int:
    from diagrams.output import output_directory
    from diagrams.plant_diagram import simulate_plant
    from diagrams.profiles import SLIP_DEMO_PERIOD_S, slip_demo_profile
    from diagrams.report import write_plant_run
    from systems.model.parameters import YoubotParameters, load_parameters

    params = YoubotParameters()
    if args.params:
        params = _option_file("--params", load_parameters, args.params)
    periods = max(1, math.ceil(args.duration / SLIP_DEMO_PERIOD_S))
    with stop_on_sigint(quiet=args.quiet) as stop:
        run = simulate_plant(
            slip_demo_profile(periods),
            args.duration,
            params,
            progress=not args.quiet,
            stop=stop,
        )
        if not _simulated_anything(run.logs, args):
            return EXIT_INTERRUPTED
        with output_directory(args.out, args.overwrite) as tmp:
            summary = write_plant_run(tmp, params, run.logs)
    keys = (
        "sim_time_s",
        "realtime_factor",
        "mode_switches",
        "slip_events",
        "max_friction_ratio",
        "interrupted",
    )
    print(json.dumps({"out": args.out, **{k: summary[k] for k in keys}}, indent=2))
    return EXIT_INTERRUPTED if stop.requested else 0


def _cmd_simulate(args) -> int:
    from diagrams.closed_loop import simulate_scenario
    from diagrams.output import output_directory
    from diagrams.report import write_scenario_run
    from diagrams.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario.duration_s = args.duration
    if args.camera:
        scenario.camera.enabled = True
    if args.diagnosis is not None:
        scenario.diagnosis = args.diagnosis
    if args.meshcat_host is not None and not args.meshcat:
        raise ValueError("--meshcat-host goes with --meshcat")
    if args.meshcat:
        config = scenario.simulation.simulator_config
        if config.target_realtime_rate == 0:  # as fast as possible: too fast to see
            config.target_realtime_rate = 1.0
    scenario.validate()
    meshcat = _live_meshcat(args.meshcat_host) if args.meshcat else None
    with stop_on_sigint(quiet=args.quiet) as stop:
        run = simulate_scenario(
            scenario, progress=not args.quiet, stop=stop, meshcat=meshcat
        )
        if not _simulated_anything(run.logs, args):
            return EXIT_INTERRUPTED
        with output_directory(args.out, args.overwrite) as tmp:
            summary = write_scenario_run(tmp, run.scenario, run.logs)
    print(json.dumps({"out": args.out, **summary}, indent=2))
    return EXIT_INTERRUPTED if stop.requested else 0


def _cmd_report(args) -> int:
    from diagrams.report import report

    if os.path.isdir(args.dir):
        check_writable_directory(args.dir, "DIR")
    summary = report(args.dir)
    print(json.dumps({"out": args.dir, **summary}, indent=2))
    return 0


#: Ranges of the `diagnose` options (argparse checks them before anything
#: runs). Cruise speed: up to 0.5 m/s, where the ramp's peak acceleration
#: 1.5 v / ramp_s (0.25 s) is 3 m/s^2, below the about 4.2 m/s^2 forward at
#: which all four wheels reach mu_s F_N (1.47 N m each, docs/model.md): the
#: healthy robot still rolls.
DIAGNOSE_SPEED_MPS = 0.5
#: Start velocity: the youBot's top speed [m/s] and a yaw rate [rad/s] that
#: the residuals' coasting reference covers.
DIAGNOSE_START_SPEED_MPS = 0.8
DIAGNOSE_START_YAW_RATE_RADPS = 1.0


def _diagnosis_config(args):
    """The DiagnosisConfig of the `diagnose` options (each range already
    checked by argparse); a ValueError naming the options for a bad
    combination."""
    from diagrams.diagnosis import DiagnosisConfig
    from diagrams.scenario import CameraLoopConfig
    from systems.model.motions import MotionConfig
    from systems.model.parameters import load_parameters
    from systems.sensors.pose_sensor import PoseNoiseConfig

    if args.effectiveness is not None and args.fault_kind != "partial":
        raise ValueError("--effectiveness needs --fault-kind partial")
    noise = PoseNoiseConfig(seed=args.seed)
    if args.noise is not None:
        sigma_xy, sigma_deg, rate = args.noise
        noise = PoseNoiseConfig(
            rate_hz=rate,
            position_sigma_m=sigma_xy,
            heading_sigma_rad=math.radians(sigma_deg),
            seed=args.seed,
        )
    motion = MotionConfig()
    if args.speed is not None:
        motion.speed_mps = args.speed
    plant = None
    if args.plant_params is not None:
        plant = _option_file("--plant-params", load_parameters, args.plant_params)
    config = DiagnosisConfig(
        plant_robot=plant,
        motion=motion,
        noise=noise.validate(),
        camera=CameraLoopConfig(enabled=args.camera),
        fault_kind=args.fault_kind,
        start_pose=(0.0, 0.0, math.radians(args.start_heading)),
        start_velocity=tuple(args.start_velocity),
    )
    if args.effectiveness is not None:
        config.effectiveness = args.effectiveness
    return config.validate()


def _cmd_diagnose(args) -> int:
    from tqdm import tqdm

    from diagrams.diagnosis import describe_call, false_alarm_calls, matrix_calls
    from diagrams.output import output_directory
    from diagrams.parallel import CallFailed, cluster_options, run_calls
    from diagrams.report import write_diagnosis_report

    config = _diagnosis_config(args)
    cluster = cluster_options(args)
    strategies = ("tables", "bank") if args.strategy == "both" else (args.strategy,)
    matrices = {s: matrix_calls(s, config, args.seed) for s in strategies}
    calls = [call for s in strategies for call in matrices[s]]
    calls += false_alarm_calls(config, args.false_alarm_runs, args.seed)
    with (
        stop_on_sigint("cancelling the runs not finished", args.quiet) as stop,
        tqdm(total=len(calls), desc="diagnose", unit="run", disable=args.quiet) as bar,
    ):
        results = run_calls(calls, progress=bar, stop=stop, **cluster)
        failed = [
            {**describe_call(call), "error": result.error}
            for call, result in zip(calls, results)
            if isinstance(result, CallFailed)
        ]
        results = [None if isinstance(r, CallFailed) else r for r in results]
        runs = {}
        for s in strategies:
            done, results = results[: len(matrices[s])], results[len(matrices[s]) :]
            runs[s] = [run for run in done if run is not None]
        false_alarms = [run for run in results if run is not None]
        for entry in failed:
            print(f"failed: {json.dumps(entry)}", file=sys.stderr)
        bar.close()
        if not any(runs.values()):
            if failed and not stop.requested:
                print("every diagnosis run failed; nothing written", file=sys.stderr)
                return 1
            print(
                "interrupted before the first run ended; nothing written",
                file=sys.stderr,
            )
            return EXIT_INTERRUPTED
        with output_directory(args.out, args.overwrite) as tmp:
            summary = write_diagnosis_report(
                runs, false_alarms, config, tmp, stop.requested, failed
            )
    print(json.dumps({"out": args.out, **summary}, indent=2))
    return EXIT_INTERRUPTED if stop.requested else (1 if failed else 0)


def _cmd_fault_matrix(args) -> int:
    from diagrams.fault_matrix import default_cases, run_cases, write_fault_matrix
    from diagrams.output import output_directory
    from diagrams.parallel import cluster_options
    from systems.model.faults import FAULT_KINDS

    cluster = cluster_options(args)
    cases = default_cases(args.kinds or FAULT_KINDS, pairs=args.pairs)

    def echo(line):
        if not args.quiet:
            print(line, file=sys.stderr, flush=True)

    with stop_on_sigint("cancelling the cases not finished", args.quiet) as stop:
        runs = run_cases(cases, stop=stop, echo=echo, **cluster)
        if not runs:
            print(
                "interrupted before the first case ended; nothing written",
                file=sys.stderr,
            )
            return EXIT_INTERRUPTED
        with output_directory(args.out, args.overwrite) as tmp:
            summary = write_fault_matrix(tmp, runs, interrupted=stop.requested)
    print(json.dumps({"out": args.out, **summary}, indent=2))
    if stop.requested:
        return EXIT_INTERRUPTED
    return 0 if summary["passed"] else 1


def _cmd_bench(args) -> int:
    from diagrams.bench import main

    return main(args)


def _simulated_anything(logs, args) -> bool:
    """False (after saying so) when Ctrl-C came before the first step."""
    if logs.time.size > 1:
        return True
    if not args.quiet:
        print(
            "interrupted before the simulation started; nothing written",
            file=sys.stderr,
        )
    return False


def _live_meshcat(host: str | None):
    """A Meshcat server for `simulate --meshcat` on `host` (loopback unless
    `--meshcat-host` opens it wider, with a warning); its URL goes to
    stderr."""
    from diagrams.viz.replay import LOOPBACK_HOST, quiet_meshcat

    host = LOOPBACK_HOST if host is None else host
    if host != LOOPBACK_HOST:
        print(
            f"warning: the live view listens on {host}: whoever reaches this "
            "machine there can see and drive the viewer",
            file=sys.stderr,
            flush=True,
        )
    meshcat = quiet_meshcat(host)
    print(
        f"live view: {meshcat.web_url()} (while the simulation runs)",
        file=sys.stderr,
        flush=True,
    )
    return meshcat


def _option_file(option, load, path):
    """`load(path)`, its errors prefixed with the option."""
    try:
        return load(path)
    except FileNotFoundError as e:
        raise FileNotFoundError(f"{option} {e}") from e
    except ValueError as e:
        raise ValueError(f"{option} {e}") from e


# ------------------------------------------------------------ option values
def _number(allowed: str, predicate, kind=float):
    """An argparse `type` for a finite number (`kind`) that satisfies
    `predicate`; its error (ArgumentTypeError, which argparse prefixes with
    the option's name) says what is `allowed`."""
    noun = "an integer" if kind is int else "a number"

    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is invalid: must be {noun} {allowed}"
            ) from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(
                f"{text} is invalid: must be finite and {allowed}"
            )
        if not predicate(value):
            raise argparse.ArgumentTypeError(f"{text} is invalid: must be {allowed}")
        return value

    parse.__name__ = noun  # argparse names the type in some messages
    return parse


def _fault_kinds(text):
    """An argparse `type` for a comma-separated list of fault kinds."""
    from systems.model.faults import FAULT_KINDS

    kinds = tuple(k.strip() for k in text.split(",") if k.strip())
    for kind in kinds:
        if kind not in FAULT_KINDS:
            raise argparse.ArgumentTypeError(
                f"{kind!r} is invalid: must be one of {', '.join(FAULT_KINDS)}"
            )
    if not kinds:
        raise argparse.ArgumentTypeError(
            f"{text!r} is invalid: name at least one of {', '.join(FAULT_KINDS)}"
        )
    if len(set(kinds)) != len(kinds):
        raise argparse.ArgumentTypeError(f"{text!r} is invalid: a kind is repeated")
    return kinds


_POSITIVE = _number("> 0", lambda v: v > 0)
_NONNEGATIVE_INT = _number(">= 0", lambda v: v >= 0, int)
_POSITIVE_INT = _number(">= 1", lambda v: v >= 1, int)
_DIAGNOSE_SPEED = _number(
    f"in (0, {DIAGNOSE_SPEED_MPS}] m/s", lambda v: 0 < v <= DIAGNOSE_SPEED_MPS
)
_FRACTION = _number("in (0, 1)", lambda v: 0 < v < 1)
_HEADING_DEG = _number("in [-180, 180] degrees", lambda v: -180 <= v <= 180)


class _NumbersAction(argparse.Action):
    """An option of several numbers, each checked by name (`CHECKS`: name,
    what is allowed, predicate)."""

    CHECKS = ()

    def __call__(self, parser, namespace, values, option_string=None):
        parsed = []
        for text, (name, allowed, predicate) in zip(values, self.CHECKS):
            try:
                parsed.append(_number(allowed, predicate)(text))
            except argparse.ArgumentTypeError as e:
                raise argparse.ArgumentError(self, f"{name} = {e}") from None
        setattr(namespace, self.dest, parsed)


class _NoiseAction(_NumbersAction):
    """--noise SIGMA_M SIGMA_DEG RATE_HZ."""

    CHECKS = (
        ("SIGMA_M", ">= 0 m", lambda v: v >= 0),
        ("SIGMA_DEG", ">= 0 degrees", lambda v: v >= 0),
        ("RATE_HZ", "> 0 Hz", lambda v: v > 0),
    )


class _StartVelocityAction(_NumbersAction):
    """--start-velocity UX UY W."""

    _SPEED = f"in [-{DIAGNOSE_START_SPEED_MPS}, {DIAGNOSE_START_SPEED_MPS}] m/s"
    CHECKS = (
        ("UX", _SPEED, lambda v: abs(v) <= DIAGNOSE_START_SPEED_MPS),
        ("UY", _SPEED, lambda v: abs(v) <= DIAGNOSE_START_SPEED_MPS),
        (
            "W",
            f"in [-{DIAGNOSE_START_YAW_RATE_RADPS}, {DIAGNOSE_START_YAW_RATE_RADPS}] "
            "rad/s",
            lambda v: abs(v) <= DIAGNOSE_START_YAW_RATE_RADPS,
        ),
    )


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: the usage block is for --help."""

    def error(self, message):
        self.exit(
            EXIT_USER_ERROR, f"{self.prog}: error: {message} (see {self.prog} -h)\n"
        )


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        drake = version("drake")
    except PackageNotFoundError:
        drake = "unknown"
    return f"mecanum-ftc {version('mecanum-ftc')} (drake {drake})"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="mecanum-ftc",
        description="Fault-tolerant control of a 4-mecanum-wheel youBot: "
        "Drake simulations of the slip model, fault diagnosis and "
        "navigation-function control. Errors are one line (exit 2); Ctrl-C "
        "stops a run and writes what exists (exit 130), twice quits at once.",
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    common = _Parser(add_help=False)
    common.add_argument(
        "--debug",
        action="store_true",
        help="on an error, also print its traceback",
    )
    quiet = _Parser(add_help=False)
    quiet.add_argument(
        "--quiet",
        action="store_true",
        help="print only the resulting JSON (no progress bar, no notes)",
    )
    writes = _Parser(add_help=False)
    writes.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing non-empty --out folder (it is kept until "
        "the new results are complete); without it such a folder is refused",
    )

    plant = sub.add_parser(
        "plant",
        parents=[common, quiet, writes],
        help="simulate the slip plant under the slip demonstration "
        "torque profile; write plots, logs and summary.json",
    )
    plant.add_argument(
        "--out",
        default="out/plant",
        metavar="DIR",
        help="output folder (default out/plant)",
    )
    plant.add_argument(
        "--duration",
        type=_POSITIVE,
        default=20.0,
        metavar="S",
        help="simulated seconds, > 0 (default 20)",
    )
    plant.add_argument(
        "--params",
        metavar="YAML",
        help="youBot parameter file (missing keys keep the defaults; "
        "see systems/model/parameters.py)",
    )
    plant.set_defaults(func=_cmd_plant)

    simulate = sub.add_parser(
        "simulate",
        parents=[common, quiet, writes],
        help="simulate a scenario (a YAML file or a shipped name: "
        "scenario1, scenario2, scenario3, lab); write "
        "summary.json, figures, replay.html and logs",
    )
    simulate.add_argument(
        "scenario",
        help="scenario YAML file, or a shipped name (scenario1, scenario2, "
        "scenario3, lab)",
    )
    simulate.add_argument("--out", required=True, metavar="DIR", help="output folder")
    simulate.add_argument(
        "--duration",
        type=_POSITIVE,
        metavar="S",
        help="simulated seconds, > 0 (overrides the scenario's duration_s)",
    )
    simulate.add_argument(
        "--camera",
        action="store_true",
        help="pose feedback from the rendered ceiling camera "
        "and its marker estimator instead of the ground "
        "truth (the scenario's camera.enabled)",
    )
    simulate.add_argument(
        "--diagnosis",
        choices=("oracle", "bank"),
        help="where the controller's fault state comes from (overrides the "
        "scenario's diagnosis): the injected truth, or the hypothesis bank",
    )
    simulate.add_argument(
        "--meshcat",
        action="store_true",
        help="show the robot live in Meshcat while simulating, paced to "
        "real time unless the scenario sets simulator_config."
        "target_realtime_rate (the URL is printed on stderr); the view "
        "closes with the command",
    )
    simulate.add_argument(
        "--meshcat-host",
        metavar="HOST",
        help="the address the live view listens on (default 127.0.0.1, this "
        "machine only; '*' or 0.0.0.0 is every interface: anyone who "
        "reaches the machine sees and drives the viewer)",
    )
    simulate.set_defaults(func=_cmd_simulate)

    report = sub.add_parser(
        "report",
        parents=[common, quiet],
        help="recompute summary.json and every figure of a result folder "
        "(of simulate or plant) from its logs.npz and scenario.yaml "
        "(or parameters.yaml) alone, without simulating",
    )
    report.add_argument("dir", metavar="DIR", help="result folder (rewritten in place)")
    report.set_defaults(func=_cmd_report)

    diagnose = sub.add_parser(
        "diagnose",
        parents=[common, quiet, writes],
        help="run every fault case from every first direction; "
        "write diagnosis.json, tables.md and residual plots",
    )
    diagnose.add_argument("--out", required=True, metavar="DIR", help="output folder")
    diagnose.add_argument(
        "--strategy",
        choices=("tables", "bank", "both"),
        default="both",
        help="fault isolation: the thesis's signature tables, the hypothesis "
        "bank, or both (default)",
    )
    diagnose.add_argument(
        "--noise",
        nargs=3,
        action=_NoiseAction,
        metavar=("SIGMA_M", "SIGMA_DEG", "RATE_HZ"),
        help="pose noise: position sigma >= 0 [m], heading sigma >= 0 "
        "[deg], rate > 0 [Hz] (default: PoseNoiseConfig's, "
        "2 mm, 0.3 deg, 30 Hz)",
    )
    diagnose.add_argument(
        "--camera",
        action="store_true",
        help="measure the pose with the rendered ceiling "
        "camera instead of --noise on the ground truth",
    )
    diagnose.add_argument(
        "--speed",
        type=_DIAGNOSE_SPEED,
        metavar="MPS",
        help=f"cruise speed of the diagnostic motions, in (0, {DIAGNOSE_SPEED_MPS}] "
        "m/s (default 0.2; the cruise distance stays 0.12 m)",
    )
    diagnose.add_argument(
        "--plant-params",
        metavar="YAML",
        help="youBot parameter file of the simulated robot (missing keys keep "
        "the defaults); the diagnosis keeps the nominal parameters: model error",
    )
    diagnose.add_argument(
        "--fault-kind",
        choices=("loss", "partial", "locked"),
        default="loss",
        help="loss: a faulty wheel gets no torque (the thesis's, default); "
        "partial: --effectiveness times its torque; locked: the rotor is stuck "
        "(the wheel cannot turn and slides when forced)",
    )
    diagnose.add_argument(
        "--effectiveness",
        type=_FRACTION,
        metavar="E",
        help="with --fault-kind partial: the fraction of its torque a faulty "
        "wheel delivers, in (0, 1) (default 0.5)",
    )
    diagnose.add_argument(
        "--start-heading",
        type=_HEADING_DEG,
        default=0.0,
        metavar="DEG",
        help="start heading in [-180, 180] degrees (default 0)",
    )
    diagnose.add_argument(
        "--start-velocity",
        nargs=3,
        action=_StartVelocityAction,
        default=(0.0, 0.0, 0.0),
        metavar=("UX", "UY", "W"),
        help=f"start body velocity: ux, uy in [-{DIAGNOSE_START_SPEED_MPS}, "
        f"{DIAGNOSE_START_SPEED_MPS}] m/s, w in [-{DIAGNOSE_START_YAW_RATE_RADPS}, "
        f"{DIAGNOSE_START_YAW_RATE_RADPS}] rad/s (default at rest)",
    )
    diagnose.add_argument(
        "--seed",
        type=_NONNEGATIVE_INT,
        default=0,
        help="noise seed, an integer >= 0 (run k of the matrix uses SEED + k; "
        "default 0)",
    )
    diagnose.add_argument(
        "--false-alarm-runs",
        type=_NONNEGATIVE_INT,
        default=0,
        metavar="N",
        help="also run N >= 0 fault-free diagnoses (both motions back to back, "
        "first directions in turn), read by both strategies (default 0)",
    )
    from diagrams.parallel import add_cluster_arguments

    add_cluster_arguments(diagnose, one_in_process=True)
    diagnose.set_defaults(func=_cmd_diagnose)

    from diagrams.study.command import add_parser as add_study_parser

    add_study_parser(sub, parents=[common])

    from diagrams.hardware_commands import add_parsers as add_hardware_parsers

    add_hardware_parsers(sub, parents=[common, writes])

    matrix = sub.add_parser(
        "fault-matrix",
        parents=[common, quiet, writes],
        help="every single fault of each kind (scenario 1, at 5 s) and every "
        "pair of lost wheels (scenario 3's start and goal), checked against "
        "the motors, the friction and the rest after the goal: print the "
        "table (stderr) and the verdict (JSON); write fault_matrix.json, "
        "table.txt and per case its logs, summary and figure; exit status 1 "
        "when a case fails",
    )
    matrix.add_argument("--out", required=True, metavar="DIR", help="output folder")
    matrix.add_argument(
        "--kinds",
        type=_fault_kinds,
        default=None,
        metavar="KIND[,KIND...]",
        help="fault kinds of the single faults, comma-separated, from "
        "loss, partial, locked (default: all three)",
    )
    matrix.add_argument(
        "--no-pairs",
        dest="pairs",
        action="store_false",
        help="single faults only (leave out the six pairs)",
    )
    add_cluster_arguments(matrix, one_in_process=True)
    matrix.set_defaults(func=_cmd_fault_matrix)

    bench = sub.add_parser(
        "bench", parents=[common, quiet], help="print speed figures as JSON"
    )
    bench.add_argument(
        "--duration",
        type=_POSITIVE,
        default=20.0,
        metavar="S",
        help="simulated seconds of the plant benchmark, > 0 (default 20)",
    )
    bench.add_argument(
        "--repeats",
        type=_POSITIVE_INT,
        default=3,
        metavar="N",
        help="runs per figure, >= 1; the best wall time is kept (default 3)",
    )
    bench.set_defaults(func=_cmd_bench)
    return parser


#: What a user can cause and fix: reported in one line, exit status 2.
def _user_errors():
    from systems.plant.slip_plant import ZenoError

    return (ValueError, OSError, ZenoError)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    prog = f"mecanum-ftc {args.command}"
    try:
        if getattr(args, "out", None) is not None and getattr(args, "check_out", True):
            check_output_directory(args.out, args.overwrite)
        return args.func(args)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:
        if not isinstance(e, _user_errors()):
            raise
        if args.debug:
            traceback.print_exc()
        print(f"{prog}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return EXIT_USER_ERROR
