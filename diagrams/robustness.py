"""The diagnosis away from its tuning point: the fault matrix and fault-free
runs of both strategies for each robustness case (other speeds, noise levels,
plant parameters, fault kinds and start states), as a Markdown table.

    python -m diagrams.robustness --out out/robustness.md [--cases ...]

Each case is the shipped `DiagnosisConfig` with one thing changed; the
plant's parameters change alone (the diagnosis keeps the nominal ones).
"""

import argparse
import dataclasses
import math
import os
import sys

from diagrams.analysis.diagnosis import summarize
from diagrams.diagnosis import DiagnosisConfig, false_alarm_calls, matrix_calls
from diagrams.output import write_json
from diagrams.parallel import add_cluster_arguments, cluster_options, run_calls
from systems.model.files import write_text_atomically
from systems.model.parameters import YoubotParameters
from systems.sensors.pose_sensor import PoseNoiseConfig

_NOMINAL = YoubotParameters()


def _speed(v):
    return lambda c: dataclasses.replace(
        c, motion=dataclasses.replace(c.motion, speed_mps=v)
    )


def _noise(sigma_m, sigma_deg, rate_hz):
    return lambda c: dataclasses.replace(
        c,
        noise=PoseNoiseConfig(
            rate_hz=rate_hz,
            position_sigma_m=sigma_m,
            heading_sigma_rad=math.radians(sigma_deg),
        ),
    )


def _plant(**fields):
    return lambda c: dataclasses.replace(
        c, plant_robot=dataclasses.replace(_NOMINAL, **fields)
    )


#: Case name -> the change to the shipped configuration. "headings" spreads
#: the start heading over [-180, 180] degrees across the runs.
CASES = {
    "shipped": lambda c: c,
    "speed 0.1 m/s": _speed(0.1),
    "speed 0.3 m/s": _speed(0.3),
    "noise 4 mm / 0.6 deg / 30 Hz": _noise(0.004, 0.6, 30.0),
    "noise 2 mm / 0.3 deg / 15 Hz": _noise(0.002, 0.3, 15.0),
    "plant mass and yaw inertia +10 %": _plant(
        total_mass_kg=1.1 * _NOMINAL.total_mass_kg,
        yaw_inertia_kgm2=1.1 * _NOMINAL.yaw_inertia_kgm2,
    ),
    "plant mass and yaw inertia -10 %": _plant(
        total_mass_kg=0.9 * _NOMINAL.total_mass_kg,
        yaw_inertia_kgm2=0.9 * _NOMINAL.yaw_inertia_kgm2,
    ),
    "plant axle damping 0.02": _plant(wheel_damping_Nms=0.02),
    "start headings -180..180 deg": lambda c: c,
    "start yaw rate 0.05 rad/s": lambda c: dataclasses.replace(
        c, start_velocity=(0.0, 0.0, 0.05)
    ),
    "partial faults, e = 0.5": lambda c: dataclasses.replace(
        c, fault_kind="partial", effectiveness=0.5
    ),
    "locked wheels": lambda c: dataclasses.replace(c, fault_kind="locked"),
}
_SPREAD = "start headings -180..180 deg"


def case_calls(name, false_alarm_runs=100, seed=0, strategies=("tables", "bank")):
    """One case's runs as (function, args) pairs (`diagrams.parallel`):
    {strategy: every fault set from every first direction, "fault_free":
    `false_alarm_runs` fault-free diagnoses}."""
    config = CASES[name](DiagnosisConfig()).validate()
    headings = fault_free_headings = None
    if name == _SPREAD:
        headings = [math.radians(-180 + 36 * k) for k in range(11)]
        fault_free_headings = [
            math.radians(-180 + 360 * k / max(false_alarm_runs - 1, 1))
            for k in range(false_alarm_runs)
        ]
    calls = {
        s: matrix_calls(s, config, seed, start_headings=headings) for s in strategies
    }
    calls["fault_free"] = false_alarm_calls(
        config, false_alarm_runs, seed, start_headings=fault_free_headings
    )
    return calls


def run_cases(
    names,
    false_alarm_runs=100,
    seed=0,
    strategies=("tables", "bank"),
    workers=1,
    progress=None,
    **cluster,
):
    """{case: {strategy: summary}}: every run of every case in one batch on
    `workers` (`diagrams.parallel.run_calls`, with its `cluster` options
    scheduler and security; 1: in this process)."""
    groups = {n: case_calls(n, false_alarm_runs, seed, strategies) for n in names}
    calls = [c for group in groups.values() for runs in group.values() for c in runs]
    if progress is not None:
        progress.total = len(calls)
        progress.refresh()
    results = iter(run_calls(calls, workers=workers, progress=progress, **cluster))
    summaries = {}
    for name, group in groups.items():
        done = {key: [next(results) for _ in runs] for key, runs in group.items()}
        summaries[name] = {
            s: summarize(done[s], done["fault_free"], s) for s in strategies
        }
    return summaries


def run_case(name, false_alarm_runs=100, seed=0, strategies=("tables", "bank")):
    """{strategy: summary} of one case, in this process."""
    return run_cases([name], false_alarm_runs, seed, strategies)[name]


def markdown(results) -> str:
    def number(v):
        return "-" if v is None else f"{v:.2f}"

    def kind(r):
        # Of the correctly isolated faulty runs: the locked belief right.
        return f"{r['kind_correct']}/{r['kind_judged']}" if "kind_judged" in r else "-"

    lines = [
        "| case | strategy | accuracy | faulty runs correct | faulty runs said "
        "healthy | inconclusive | false alarms / fault-free runs | detection p95 [s] "
        "| isolation p95 [s] | effectiveness error p95 | kind right |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for case, summaries in results.items():
        for s, r in summaries.items():
            lines.append(
                f"| {case} | {s} | {r['accuracy']:.3f} | "
                f"{r['faulty_runs_correct']}/{r['faulty_runs']} | "
                f"{r['faulty_runs_reported_healthy']} | {r['inconclusive']} | "
                f"{r['false_alarms']}/{r['fault_free_runs']} | "
                f"{number(r['detection_delay_p95_s'])} | "
                f"{number(r['isolation_time_p95_s'])} | "
                f"{number(r.get('effectiveness_error_p95'))} | {kind(r)} |"
            )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m diagrams.robustness", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "--out",
        required=True,
        metavar="FILE.md",
        help="the Markdown table (the summaries as JSON beside it, FILE.json)",
    )
    parser.add_argument(
        "--cases",
        nargs="*",
        choices=list(CASES),
        default=list(CASES),
        metavar="CASE",
        # argparse formats help with %: the case names' "10 %" must be escaped.
        help=f"cases to run (default all: {', '.join(CASES)})".replace("%", "%%"),
    )
    parser.add_argument(
        "--false-alarm-runs",
        type=int,
        default=100,
        metavar="N",
        help="fault-free diagnoses per case, >= 0 (default 100)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="noise seed, >= 0 (default 0)",
    )
    add_cluster_arguments(parser, one_in_process=True)
    args = parser.parse_args(argv)
    try:
        cluster = cluster_options(args)
    except ValueError as e:
        parser.error(str(e))
    folder = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(folder):
        parser.error(f"--out {args.out}: no such folder {folder!r}")
    from tqdm import tqdm

    with tqdm(desc="robustness", unit="run") as bar:
        results = run_cases(
            args.cases,
            args.false_alarm_runs,
            args.seed,
            progress=bar,
            **cluster,
        )
    write_json(args.out.rsplit(".", 1)[0] + ".json", results)
    write_text_atomically(args.out, markdown(results))
    print(markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
