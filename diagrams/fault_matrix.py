"""`mecanum-ftc fault-matrix`: every single fault and every pair, checked
against what a real youBot can do.

Cases (oracle diagnosis, the scenario's controller):
- every single fault of every kind ("loss", "partial" with e = 0.5,
  "locked") on scenario 1's start and goal, appearing at 5 s; a locked wheel
  leaves two degrees of freedom, so that case tracks position only;
- every pair of "loss" faults from t = 0 on scenario 3's start and goal,
  position only.

A case passes (`check_case`) when the robot reaches the goal without
collision, no wheel turns faster than the motor's no-load speed, wheels
slip at most 5 % of the time, no applied torque exceeds what the motor gives
at that speed, and the robot is at rest (`REST_SPEED_MPS`,
`REST_YAW_RATE_RADPS`) within 10 s of reaching the goal position and stays
so to the end.

A result folder holds ``fault_matrix.yaml`` (the cases run, in order, and
whether Ctrl-C cut the batch short) and per case ``cases/NAME/`` with
``scenario.yaml`` and ``logs.npz`` (as `simulate` writes them), then what
`report_fault_matrix` makes of them alone (so `mecanum-ftc report DIR`
remakes it): each case's ``summary.json`` and ``fault_case.png``, and
``fault_matrix.json`` and ``table.txt`` for the whole matrix.
"""

# No `from __future__ import annotations`: pydrake.common.yaml needs the
# field types at run time.
import dataclasses
import itertools
import os

from pydrake.common.yaml import yaml_dump_typed

from diagrams.analysis.logs import Logs, run_status
from diagrams.analysis.scenario import (
    REST_SPEED_MPS,
    REST_YAW_RATE_RADPS,
    summarize_scenario,
)
from diagrams.output import LOGS, SCENARIO, SUMMARY, write_json
from diagrams.scenario import ScenarioConfig, WheelFaultConfig, load_scenario
from diagrams.viz.figures import FAULT_CASE_FIGURE
from systems.model.faults import FAULT_KINDS, LOCKED, PARTIAL
from systems.model.files import write_text_atomically
from systems.model.validation import load_yaml_typed

#: Acceptance limits of a case.
MAX_SLIP_TIME_FRACTION = 0.05
MAX_SETTLE_S = 10.0
#: Effectiveness of the "partial" single faults.
PARTIAL_EFFECTIVENESS = 0.5
SINGLE_FAULT_TIME_S = 5.0

RECORD = "fault_matrix.yaml"
REPORT = "fault_matrix.json"
TABLE = "table.txt"
CASES = "cases"
CASE_FIGURE = next(iter(FAULT_CASE_FIGURE))

#: What `fault-matrix` writes.
FAULT_MATRIX_FILES = {
    RECORD: "the cases run, in order, and whether Ctrl-C stopped the batch "
    "(`report` reads it back)",
    f"{CASES}/NAME/scenario.yaml, logs.npz": "each case's scenario and logs, as "
    "`simulate` writes them",
    f"{CASES}/NAME/summary.json": "each case's summary (that of `simulate`)",
    f"{CASES}/NAME/{CASE_FIGURE}": "figure: each case's "
    + FAULT_CASE_FIGURE[CASE_FIGURE],
    REPORT: "the acceptance limits, and per case its checks, whether it "
    "passed and its summary; passed: every case passed",
    TABLE: "the table the command prints, one row per case",
}


@dataclasses.dataclass
class Case:
    """One case of the matrix: its name (the folder under cases/) and its
    scenario."""

    name: str
    scenario: ScenarioConfig


def single_fault_case(
    wheel: int, kind: str = "loss", time_s: float = SINGLE_FAULT_TIME_S
) -> Case:
    """Scenario 1's start and goal, wheel `wheel` (1..4) failing with `kind`
    at `time_s`."""
    scenario = load_scenario("scenario1")
    scenario.faults.wheels = [wheel]
    scenario.faults.kinds = [
        WheelFaultConfig(wheel, kind, PARTIAL_EFFECTIVENESS)
        if kind == PARTIAL
        else WheelFaultConfig(wheel, kind)
    ]
    scenario.faults.time_s = time_s
    scenario.control_heading = kind != LOCKED  # a lock leaves two DOF
    scenario.name = f"wheel {wheel} {kind} at {time_s:g} s"
    return Case(f"single_{wheel}_{kind}", scenario.validate())


def pair_case(pair) -> Case:
    """Scenario 3's start and goal, the wheels of `pair` lost from t = 0."""
    scenario = load_scenario("scenario3")
    scenario.faults.wheels = list(pair)
    scenario.faults.kinds = []
    scenario.faults.time_s = 0.0
    scenario.control_heading = False
    scenario.name = f"wheels {pair[0]}&{pair[1]} loss from 0 s"
    return Case(f"pair_{pair[0]}{pair[1]}", scenario.validate())


def default_cases(kinds=FAULT_KINDS, pairs: bool = True) -> list[Case]:
    """The single faults of `kinds` (in that order, wheels 1..4) and, with
    `pairs`, the six pairs."""
    cases = [single_fault_case(w, k) for k in kinds for w in range(1, 5)]
    if pairs:
        cases += [pair_case(p) for p in itertools.combinations(range(1, 5), 2)]
    return cases


def check_case(summary: dict) -> dict:
    """The acceptance checks of one case (its `summarize_scenario`): name
    -> passed."""
    settle = summary["settle_after_goal_s"]
    return {
        "goal_reached": bool(summary["reached_goal"]),
        "no_collision": not summary["collided"],
        "wheel_speed_within_no_load": summary["max_wheel_speed_radps"]
        <= summary["motor_no_load_speed_radps"],
        "slip_time_fraction_ok": summary["slip_time_fraction"]
        <= MAX_SLIP_TIME_FRACTION,
        "torque_within_available": summary["max_torque_above_available_Nm"] <= 1e-9,
        "at_rest_after_goal": settle is not None and settle <= MAX_SETTLE_S,
    }


# --------------------------------------------------------------------- table
#: (header, format) of the table's columns.
TABLE_COLUMNS = (
    ("case", "{:<16}"),
    ("goal", "{:>5}"),
    ("t_goal", "{:>7}"),
    ("settle", "{:>7}"),
    ("|w|max", "{:>7}"),
    ("slip", "{:>6}"),
    ("motor", "{:>6}"),
    ("F/muN", "{:>6}"),
    ("pass", "{:>5}"),
)

#: What the columns hold.
TABLE_LEGEND = (
    "t_goal: time to the goal position [s]; settle: at rest this long after "
    "it [s]; |w|max: largest wheel speed [rad/s] (no-load speed {no_load:.1f}); "
    "slip: time share with a wheel slipping; motor: time share with a wheel "
    "on its back-EMF limit; F/muN: largest contact force over mu_s F_N"
)


def _fmt(value, spec="{:.1f}"):
    return "-" if value is None else spec.format(value)


def table_header() -> str:
    return " ".join(spec.format(name) for name, spec in TABLE_COLUMNS)


def table_row(name: str, summary: dict, checks: dict) -> str:
    values = (
        name,
        "yes" if summary["reached_goal"] else "NO",
        _fmt(summary["time_to_goal_position_s"]),
        _fmt(summary["settle_after_goal_s"]),
        _fmt(summary["max_wheel_speed_radps"]),
        _fmt(summary["slip_time_fraction"], "{:.3f}"),
        _fmt(summary["motor_limited_fraction"], "{:.3f}"),
        _fmt(summary["max_friction_ratio"], "{:.2f}"),
        "ok" if all(checks.values()) else "FAIL",
    )
    return " ".join(spec.format(v) for (_, spec), v in zip(TABLE_COLUMNS, values))


# ----------------------------------------------------------------- running
@dataclasses.dataclass
class CaseRun:
    """A simulated case: its name, scenario and logs."""

    name: str
    scenario: ScenarioConfig
    logs: Logs


def simulate_case(case: Case) -> CaseRun:
    """One case, simulated to its end."""
    from diagrams.closed_loop import simulate_scenario

    run = simulate_scenario(case.scenario)
    return CaseRun(case.name, run.scenario, run.logs)


@dataclasses.dataclass
class CaseFailed:
    """A case whose simulation raised (`diagrams.parallel.CallFailed`)."""

    name: str
    error: str


def run_cases(cases, stop=None, echo=None, **cluster) -> list:
    """Simulates `cases`, each in full, with `diagrams.parallel.run_calls`
    (`cluster`: its workers, scheduler and security; default one process per
    core) and returns them in order: a CaseRun each, or a CaseFailed for a
    case whose simulation failed (once: it is not retried). `echo` (a
    callable) gets the table's header and then each case's row as it ends.
    When `stop()` turns true the cases not finished are left out (an
    incomplete run is not a result)."""
    from diagrams.parallel import CallFailed, run_calls

    def result(k, run):
        if isinstance(run, CallFailed):
            return CaseFailed(cases[k].name, run.error)
        return run

    def row(k, run):
        run = result(k, run)
        if isinstance(run, CaseFailed):
            echo(failed_row(run))
            return
        summary = summarize_scenario(run.scenario, run.logs)
        echo(table_row(run.name, summary, check_case(summary)))

    if echo is not None:
        echo(table_header())
    runs = run_calls(
        [(simulate_case, (case,)) for case in cases],
        on_result=None if echo is None else row,
        stop=stop,
        **cluster,
    )
    return [result(k, run) for k, run in enumerate(runs) if run is not None]


def failed_row(failed: CaseFailed) -> str:
    return f"{failed.name:<24} failed: {failed.error}"


# ---------------------------------------------------------- writing, report
@dataclasses.dataclass
class FaultMatrixRecord:
    """fault_matrix.yaml: what the batch ran."""

    #: The cases run, in order (folders under cases/).
    cases: list[str] = dataclasses.field(default_factory=list)
    #: Ctrl-C stopped the batch before its last case.
    interrupted: bool = False
    #: The cases whose simulation failed, with the error (not in `cases`).
    failed: dict[str, str] = dataclasses.field(default_factory=dict)


def write_fault_matrix(out_dir, runs, interrupted: bool = False) -> dict:
    """What `fault-matrix` writes into `out_dir` (a fresh folder): the
    record, each case's scenario and logs, then `report_fault_matrix` on
    them. Returns its summary."""
    failed = {r.name: r.error for r in runs if isinstance(r, CaseFailed)}
    runs = [r for r in runs if not isinstance(r, CaseFailed)]
    for run in runs:
        folder = os.path.join(out_dir, CASES, run.name)
        os.makedirs(folder, exist_ok=True)
        write_text_atomically(
            os.path.join(folder, SCENARIO), yaml_dump_typed(run.scenario)
        )
        run.logs.save(os.path.join(folder, LOGS))
    record = FaultMatrixRecord([r.name for r in runs], interrupted, failed)
    write_text_atomically(os.path.join(out_dir, RECORD), yaml_dump_typed(record))
    return report_fault_matrix(out_dir)


def report_fault_matrix(out_dir) -> dict:
    """Each case's summary.json and figure, fault_matrix.json and table.txt
    of a fault-matrix folder, from its fault_matrix.yaml and the cases'
    scenario.yaml and logs.npz alone. Returns the summary: passed (every
    case passed and none is missing), interrupted, the count of cases that
    passed, and per case whether it passed."""
    from diagrams.viz.figures import fault_case_figure, save_figure

    record = load_yaml_typed(FaultMatrixRecord, filename=os.path.join(out_dir, RECORD))
    report = {
        "limits": {
            "max_slip_time_fraction": MAX_SLIP_TIME_FRACTION,
            "max_settle_after_goal_s": MAX_SETTLE_S,
            "rest_speed_mps": REST_SPEED_MPS,
            "rest_yaw_rate_radps": REST_YAW_RATE_RADPS,
        },
        "interrupted": record.interrupted,
        "cases": {},
    }
    rows, no_load = [table_header()], None
    for name in record.cases:
        folder = os.path.join(out_dir, CASES, name)
        scenario = load_scenario(os.path.join(folder, SCENARIO))
        logs = Logs.load(os.path.join(folder, LOGS))
        summary = {**summarize_scenario(scenario, logs), **run_status(logs)}
        checks = check_case(summary)
        passed = all(checks.values())
        write_json(os.path.join(folder, SUMMARY), summary)
        save_figure(
            fault_case_figure(scenario, logs, summary, passed),
            os.path.join(folder, CASE_FIGURE),
            dpi=80,
        )
        report["cases"][name] = {"passed": passed, "checks": checks, "summary": summary}
        rows.append(table_row(name, summary, checks))
        no_load = summary["motor_no_load_speed_radps"]
    for name, error in record.failed.items():
        report["cases"][name] = {"passed": False, "error": error}
        rows.append(failed_row(CaseFailed(name, error)))
    passed = [name for name, c in report["cases"].items() if c["passed"]]
    report["passed"] = (
        len(passed) == len(record.cases)
        and not record.failed
        and not record.interrupted
    )
    write_json(os.path.join(out_dir, REPORT), report)
    if record.interrupted:
        rows.append("(Ctrl-C stopped the batch after these cases)")
    if no_load is not None:
        rows.append(TABLE_LEGEND.format(no_load=no_load))
    write_text_atomically(os.path.join(out_dir, TABLE), "\n".join(rows) + "\n")
    return {
        "passed": report["passed"],
        "interrupted": record.interrupted,
        "cases_passed": f"{len(passed)}/{len(report['cases'])}",
        "cases": {name: c["passed"] for name, c in report["cases"].items()},
    }
