"""What the commands write, and `mecanum-ftc report DIR`: every summary and
figure of a result folder recomputed from the folder alone.

A run's folder holds its configuration (``scenario.yaml`` or
``parameters.yaml``) and ``logs.npz`` (`diagrams.analysis.logs`). The
`simulate` and `plant` commands write those two and then run the same
report as `report DIR` does: summary.json, the figures and (for a scenario)
replay.html. Every file is written all or nothing; result folders as a
whole through `diagrams.output`.

A run stopped by Ctrl-C (the logs' record ``interrupted``) is reported like
any other, up to the time it reached (``sim_time_s``), with
``"interrupted": true`` in its summary.
"""

import json
import os

from pydrake.common.yaml import yaml_dump_typed

from diagrams.analysis.diagnosis import (
    fault_set_name,
    run_record,
    signature_table_markdown,
    summarize,
)
from diagrams.analysis.logs import Logs, run_status
from diagrams.analysis.plant import summarize_plant_run
from diagrams.analysis.scenario import fault_strike_time, summarize_scenario
from diagrams.output import LOGS, PARAMETERS, SCENARIO, SUMMARY, write_json
from diagrams.scenario import ScenarioConfig, load_scenario
from diagrams.viz.figures import (
    plant_figures,
    residuals_figure,
    save_figure,
    scenario_figures,
)
from diagrams.viz.replay import camera_overlay, write_replay
from systems.model.faults import HYPOTHESES
from systems.model.files import write_text_atomically
from systems.model.parameters import (
    YoubotParameters,
    load_parameters,
    save_parameters,
)

REPLAY = "replay.html"
#: A robot or drive run's link statistics (and run end, watchdog stops),
#: merged into its summary.
LINK = "link.json"
DIAGNOSIS_JSON = "diagnosis.json"
TABLES = "tables.md"

#: What `simulate` writes besides its figures (`SCENARIO_FIGURES`,
#: `CAMERA_FIGURES`).
SCENARIO_FILES = {
    SCENARIO: "the scenario as run (every field, the command line's "
    "overrides applied): `simulate` and `report` read it back",
    LOGS: "every output of the closed loop at log_period_s, and the run's "
    "records (the keys below)",
    SUMMARY: "reached_goal, time_to_goal_s, final errors, min_clearance_m, "
    "torque and friction maxima, slip statistics, the motors (largest wheel "
    "speed against the no-load speed, time on the back-EMF limit, torque "
    "above what the motor gives), rest after the goal (settle_after_goal_s), "
    "faults with their kinds and when and where they struck, how the run "
    "ended (duration, at_rest, interrupted), allocation, navigation (the "
    "law) and navigation_k (its fault-free exponent k), diagnosis "
    "(source, isolated_wheels, isolation_time_s), wall-clock time and "
    "real-time factor; with the camera its estimate errors and detection "
    "rate",
    REPLAY: "self-contained Meshcat page: the run in 3D, played once; failed "
    "wheels turn red at the fault (a red ball above them), a cyan post "
    "marks each wheel the diagnosis holds faulty, from then on; with the "
    "camera, the camera and its field of view",
}

#: What `robot` and `drive` (diagrams.hardware_commands) add to what
#: `simulate` writes: the file, and its keys (merged into summary.json).
HARDWARE_FILES = {
    LINK: "the run's link records, also merged into summary.json (the keys "
    "below); `report DIR` keeps them",
}
HARDWARE_SUMMARY_KEYS = {
    "ended": (
        "robot, drive",
        "why the process ended: duration, stopped "
        "(Ctrl-C, SIGTERM), at_rest (drive: at rest at the goal)",
    ),
    "link": (
        "robot, drive",
        "per received channel (robot: "
        "MECANUM_WHEEL_COMMAND; drive: MECANUM_POSE, MECANUM_WHEEL_STATUS): "
        "messages, rejected (malformed or foreign), latency_mean_s, "
        "latency_p95_s, latency_max_s (receipt minus the sender's utime, "
        "wall clock [s]), max_gap_s (between receipts), drops (sequence "
        "jumps), restarts (of the sender), rate_hz",
    ),
    "watchdog_stops": (
        "robot",
        "each entry into the driver's safe state "
        "after commands: last_command_s (receipt of the newest "
        "command), safe_s, at_rest_s (body speed below 0.01 m/s; "
        "null if never), simulated time [s]",
    ),
    "pacing": (
        "robot, drive",
        "realtime_rate (the pace) and max_lag_s (how "
        "far the simulated time fell behind the wall clock times the "
        "pace [s]; a process slower than its pace never catches up)",
    ),
}

#: What `plant` writes besides its figures (`PLANT_FIGURES`).
PLANT_FILES = {
    PARAMETERS: "the youBot parameters of the run",
    LOGS: "the plant's outputs at every integrator step, and the run's "
    "records (the keys below)",
    SUMMARY: "mode switches, slip events and time fraction, friction and "
    "torque maxima, final pose, energy balance (actuator, damping and slip "
    "work against the kinetic energy change), wall-clock time",
}


# ------------------------------------------------------------- scenario runs
def write_scenario_run(out_dir, scenario: ScenarioConfig, logs: Logs) -> dict:
    """What `simulate` writes: the scenario and its logs, then
    `report_scenario` on them. Returns the summary."""
    write_text_atomically(os.path.join(out_dir, SCENARIO), yaml_dump_typed(scenario))
    logs.save(os.path.join(out_dir, LOGS))
    return report_scenario(out_dir)


def report_scenario(out_dir) -> dict:
    """summary.json, the figures (diagnosis.png included: every scenario has
    a fault_state source) and replay.html of a scenario run, from
    `out_dir`'s scenario.yaml and logs.npz. Returns the summary."""
    scenario = load_scenario(os.path.join(out_dir, SCENARIO))
    logs = Logs.load(os.path.join(out_dir, LOGS))
    summary = {**summarize_scenario(scenario, logs), **run_status(logs)}
    link = os.path.join(out_dir, LINK)
    if os.path.exists(link):  # a robot or drive run (diagrams.hardware_commands)
        with open(link) as f:
            summary.update(json.load(f))
    write_json(os.path.join(out_dir, SUMMARY), summary)
    for name, fig in scenario_figures(scenario, logs, summary).items():
        save_figure(fig, os.path.join(out_dir, name))
    camera = scenario.camera.sensor if "camera_pose" in logs else None
    write_replay(
        os.path.join(out_dir, REPLAY),
        logs.time,
        logs["pose"],
        logs["wheel_angles"],
        scenario.workspace.build(),
        scenario.simulated_robot,
        goal=scenario.goal,
        extra=None if camera is None else camera_overlay(camera),
        faulty_wheels=scenario.faults.wheels,
        fault_time=fault_strike_time(scenario, logs),
        fault_state=logs["fault_state"],
    )
    return summary


# ---------------------------------------------------------------- plant runs
def write_plant_run(out_dir, params: YoubotParameters, logs: Logs) -> dict:
    """What `plant` writes: the parameters and the logs, then
    `report_plant` on them. Returns the summary."""
    save_parameters(params, os.path.join(out_dir, PARAMETERS))
    logs.save(os.path.join(out_dir, LOGS))
    return report_plant(out_dir)


def report_plant(out_dir) -> dict:
    """summary.json and the figures of a plant run, from `out_dir`'s
    parameters.yaml and logs.npz. Returns the summary."""
    params = load_parameters(os.path.join(out_dir, PARAMETERS))
    logs = Logs.load(os.path.join(out_dir, LOGS))
    summary = {**summarize_plant_run(params, logs), **run_status(logs)}
    write_json(os.path.join(out_dir, SUMMARY), summary)
    for name, fig in plant_figures(params, logs).items():
        save_figure(fig, os.path.join(out_dir, name))
    return summary


def report_study(out_dir) -> dict:
    """study_summary.json and the figures of a study, from its rows (every
    row on disk, written again as rows.parquet first: a study that did not
    end has its flushes only)."""
    from diagrams.study.report import write_study_report
    from diagrams.study.rows import consolidate

    consolidate(out_dir)
    return write_study_report(out_dir)


def report_fault_matrix(out_dir) -> dict:
    """Each case's summary and figure, fault_matrix.json and table.txt of a
    fault-matrix folder, from its cases' scenarios and logs."""
    from diagrams.fault_matrix import report_fault_matrix

    return report_fault_matrix(out_dir)


#: The reports `report` knows, by the configuration file that marks a
#: result folder of that kind (checked in this order).
REPORTS = {
    SCENARIO: report_scenario,
    PARAMETERS: report_plant,
    "study.yaml": report_study,
    "fault_matrix.yaml": report_fault_matrix,
}

#: The reports whose folder holds logs.npz beside its marker (the others
#: keep their runs in subfolders).
_LOGS_BESIDE = (report_scenario, report_plant)


def report(out_dir) -> dict:
    """Recomputes the summary and figures of the result folder `out_dir`
    (see `REPORTS`); returns the summary."""
    if not os.path.isdir(out_dir):
        raise FileNotFoundError(f"no result folder {out_dir!r}")
    for marker, make_report in REPORTS.items():
        if os.path.exists(os.path.join(out_dir, marker)):
            if make_report in _LOGS_BESIDE and not os.path.exists(
                os.path.join(out_dir, LOGS)
            ):
                raise FileNotFoundError(f"{out_dir}: {marker} without {LOGS}")
            return make_report(out_dir)
    raise FileNotFoundError(
        f"{out_dir} holds no run to report on (one of: {', '.join(REPORTS)}, "
        f"with {LOGS})"
    )


# ----------------------------------------------------------------- diagnosis
#: The thesis's residual figures: (name, fault set, first direction).
THESIS_FIGURES = (
    ("fig3-4_3-5_wheel1_1a.png", (1,), "1a"),
    ("fig3-8_wheel3_1a.png", (3,), "1a"),
    ("fig3-9_3-11_wheels13_1a.png", (1, 3), "1a"),
)

#: What `diagnose` writes.
DIAGNOSIS_FILES = {
    DIAGNOSIS_JSON: "the configuration (pose measurement, noise, motion, plant "
    "model error, fault kind and effectiveness, start pose and velocity, the "
    "tables' zero bands and sign thresholds by direction), and per strategy "
    "(tables, bank) every run (true set, outcome healthy / isolated / "
    "inconclusive, isolated set, candidates left, motions, detection and "
    "isolation time, the body residuals read at each decision and the signs "
    "they were read as; the bank's effectiveness estimate and its sigma) and "
    "the summary (accuracy, faulty runs correct and reported healthy, "
    "inconclusive runs, false alarms, p95 detection and isolation times, p95 "
    "effectiveness error); with --false-alarm-runs each fault-free diagnosis "
    "and both strategies' outcome",
    TABLES: "Tables 3-2 and 3-3 fault set by fault set: the thesis's signs "
    "against the signs the simulated first motion was read as",
    **{
        name: f"figure: the body residuals, {'wheel' if len(faulty) == 1 else 'wheels'} "
        f"{'&'.join(map(str, faulty))} faulty, first motion {direction}, "
        "against the tables' zero bands and sign thresholds, with the decision "
        "and the outcome"
        for name, faulty, direction in THESIS_FIGURES
    },
}


def write_diagnosis_report(
    strategy_runs, false_alarms, config, out_dir, interrupted: bool = False, failed=()
) -> dict:
    """What `diagnose` writes: diagnosis.json (every run, per-strategy
    summaries), tables.md and the thesis's residual figures.
    strategy_runs: {strategy: [DiagnosisRun]}. `interrupted`: Ctrl-C ended
    the batch early; what ran is reported (strategies without a run left
    out, and the figures whose run is missing). `failed`: the runs whose
    simulation failed (dicts naming the run, with its error), listed as
    failed_runs and left out of the summaries."""
    strategy_runs = {s: runs for s, runs in strategy_runs.items() if runs}
    if not strategy_runs:
        raise ValueError("no diagnosis run finished: nothing to report")
    any_runs = next(iter(strategy_runs.values()))
    plant = config.plant_robot
    report = {
        "interrupted": interrupted,
        "failed_runs": list(failed),
        "config": {
            "pose_measurement": "camera" if config.camera.enabled else "noise",
            "noise": vars(config.noise),
            "motion": vars(config.motion),
            "plant_robot": None if plant is None else vars(plant),
            "fault_kind": config.fault_kind,
            "effectiveness": config.injected_effectiveness,
            "start_pose": list(config.start_pose),
            "start_velocity": list(config.start_velocity),
            "residuals": vars(config.residuals),
            "table_thresholds": {
                d: bands for r in any_runs for d, bands in r.thresholds.items()
            },
            "hypotheses": [list(h) for h in HYPOTHESES],
        },
    }
    for strategy, runs in strategy_runs.items():
        report[strategy] = {
            "summary": summarize(runs, false_alarms, strategy),
            "runs": [run_record(r) for r in runs],
        }
    if false_alarms:
        report["false_alarm_runs"] = list(false_alarms)
    write_json(os.path.join(out_dir, DIAGNOSIS_JSON), report)
    write_text_atomically(
        os.path.join(out_dir, TABLES), signature_table_markdown(any_runs)
    )
    for name, faulty, direction in THESIS_FIGURES:
        run = next(
            (
                r
                for r in any_runs
                if r.true_set == frozenset(faulty) and r.directions[0] == direction
            ),
            None,
        )
        if run is None:
            continue
        candidates = ", ".join(sorted(fault_set_name(c) for c in run.candidates))
        fig = residuals_figure(
            run.time,
            run.signals,
            [run.thresholds[d] for d in run.directions],
            f"residuals, wheels {fault_set_name(run.true_set)} faulty, "
            f"motions {' then '.join(run.directions)}: {run.outcome} "
            f"{candidates or '-'}",
            run.isolation_time_s,
        )
        save_figure(fig, os.path.join(out_dir, name))
    return {
        "interrupted": interrupted,
        "failed_runs": len(failed),
        **{s: report[s]["summary"] for s in strategy_runs},
    }
