"""The report's figures, each made once from the plot functions of
`diagrams.viz.plots`, from a scenario (or parameters) and its logs alone.

Figures are `matplotlib.figure.Figure` objects (no pyplot state); the
report decides the file (`save_figure`).
"""

import math

import numpy as np
from matplotlib.figure import Figure

from diagrams.analysis.diagnosis import fault_set_name
from diagrams.analysis.logs import Logs
from diagrams.analysis.scenario import (
    camera_estimate_errors,
    diagnosis_summary,
    fault_position,
    fault_strike_time,
    time_to_goal,
)
from diagrams.scenario import ScenarioConfig
from diagrams.viz import plots
from systems.diagnosis.hypothesis_bank import BankConfig
from systems.model.faults import HYPOTHESES, PARTIAL, fault_mask
from systems.model.files import atomic_path
from systems.model.motor import MotorCurve
from systems.model.parameters import YoubotParameters

#: The figures of a scenario run: file name -> what it shows.
SCENARIO_FIGURES = {
    "workspace.png": "workspace, potential field and path (thesis 5-2, 5-3, "
    "5-7, 5-16, 5-20)",
    "torques.png": "applied wheel torques (5-4)",
    "wheel_speeds.png": "wheel speeds against the motors' no-load speed (5-5)",
    "friction.png": "friction forces against +-mu_s F_N (5-6)",
    "pose.png": "pose versus time (5-8)",
    "body_velocity.png": "body velocities (5-9)",
    "wheel_modes.png": "wheel modes",
    "diagnosis.png": "true against believed fault state per wheel, isolation "
    "time (and the hypothesis bank's evidence when it is the source)",
}

#: Made as well when the camera closed the loop.
CAMERA_FIGURES = {
    "camera.png": "marker pose estimate errors per image, lost frames shaded",
}

#: The figures of a plant run.
PLANT_FIGURES = {
    "friction.png": "friction forces against +-mu_s F_N",
    "wheel_modes.png": "wheel modes",
    "motion.png": "body velocities, wheel speeds, torques, slip velocities",
    "path.png": "path in the world frame",
}

_WHEELS = [f"wheel {i + 1}" for i in range(4)]


def save_figure(fig: Figure, path, dpi: int = 110):
    """Writes `fig` as PNG to `path` all or nothing."""
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi)


def workspace_figure(scenario: ScenarioConfig, logs: Logs) -> Figure:
    fig = Figure(figsize=(7, 7.6))
    ax = fig.subplots()
    goal_time = time_to_goal(scenario, logs)
    reached = "goal not reached" if goal_time is None else f"goal at {goal_time:.2f} s"
    plots.plot_workspace(
        ax,
        scenario.navigation_function(0),
        logs["pose"][:, :2],
        scenario.start,
        fault_position(scenario, logs),
        title=f"{scenario.name}: path ({reached})",
        log_form=scenario.controller_config().navigation == "certified",
    )
    # Below the map, off the path.
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), fontsize=8, ncol=3)
    fig.tight_layout()
    return fig


def signals_figure(
    time,
    values,
    labels,
    ylabel,
    title,
    fault_time=None,
    bounds=None,
    *,
    bounds_label=None,
    goal_time=None,
) -> Figure:
    fig = Figure(figsize=(10, 4))
    plots.plot_signals(
        fig.subplots(),
        time,
        values,
        labels,
        ylabel,
        title,
        fault_time,
        bounds,
        bounds_label=bounds_label,
        goal_time=goal_time,
    )
    fig.tight_layout()
    return fig


def friction_figure(
    time,
    contact_forces,
    friction_limit_N,
    modes,
    title="Contact forces",
    *,
    fault_time=None,
    goal_time=None,
) -> Figure:
    fig = Figure(figsize=(10, 9))
    axes = fig.subplots(4, 1, sharex=True)
    plots.plot_friction(
        axes,
        time,
        contact_forces,
        friction_limit_N,
        modes,
        fault_time=fault_time,
        goal_time=goal_time,
    )
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def wheel_modes_figure(
    time, modes, title="Wheel modes", *, fault_time=None, goal_time=None
) -> Figure:
    fig = Figure(figsize=(10, 3.2))
    plots.plot_wheel_modes(
        fig.subplots(),
        time,
        modes,
        f"{title} (witness-triggered switches)",
        fault_time=fault_time,
        goal_time=goal_time,
    )
    fig.tight_layout()
    return fig


#: The margins of the closed loop's hypothesis bank: `add_hypothesis_bank`
#: without a config runs `BankConfig`'s (the measurement sets only the
#: noise).
_BANK = BankConfig()


def true_fault_state(scenario: ScenarioConfig, time, logs: Logs | None = None):
    """(n, 4): 1 where a wheel has failed: the injected faults from when
    they struck in the run of `logs` (`fault_strike_time`), or without logs from
    the scenario's fixed fault time (none for faults timed by the
    motion)."""
    struck = (
        scenario.faults.fixed_time_s()
        if logs is None
        else fault_strike_time(scenario, logs)
    )
    failed = np.asarray(time)[:, None] >= (math.inf if struck is None else struck)
    return failed * fault_mask(scenario.faults.wheels)[None, :]


def _diagnosis_verdict(scenario: ScenarioConfig, summary: dict, struck_s) -> str:
    truth = set(scenario.faults.wheels)
    isolated = set(summary["isolated_wheels"])
    wheels = "wheel" if len(truth) == 1 else "wheels"
    kinds = ", ".join(
        f.kind if f.kind != PARTIAL else f"partial e = {f.effectiveness:g}"
        for f in scenario.faults.wheel_faults()
    )
    if not truth:
        injected = "no fault injected"
    elif struck_s is None:
        injected = f"{wheels} {fault_set_name(truth)} ({kinds}) did not fail in the run"
    else:
        injected = (
            f"{wheels} {fault_set_name(truth)} failed ({kinds}) at {struck_s:g} s"
        )
    if not isolated:
        return f"nothing isolated; {injected}"
    verdict = "correct" if isolated == truth else "WRONG"
    when = f"{summary['isolation_time_s']:.2f} s"
    final = summary.get("final_isolation_time_s")
    if final is not None and final > summary["isolation_time_s"]:
        when += f", revised at {final:.2f} s"
    return f"isolated {fault_set_name(isolated)} at {when} ({verdict}); {injected}"


def diagnosis_figure(scenario: ScenarioConfig, logs: Logs) -> Figure:
    """The diagnosis of a scenario run: the true and the believed fault
    state per wheel, the isolation time and the time to goal; with the
    hypothesis bank as the source, its evidence (each conclusion's lead
    over its best rival against the decision and ambiguity margins), the
    samples where it was inconclusive and the excitations it asked for;
    the motion requests when logged."""
    sc, t = scenario, logs.time
    summary = diagnosis_summary(sc, logs)
    believed = logs["fault_state"] > 0.5
    inconclusive = None
    if "ambiguity" in logs:
        inconclusive = (logs["ambiguity"].sum(axis=1) > 1.5) & ~believed.any(axis=1)
    panels = ["state"]
    # The bank decides between conclusions (several hypotheses may conclude
    # the same fault set); logs written before it logged them have only the
    # hypotheses' own log-likelihoods.
    evidence = next(
        (k for k in ("conclusion_log_likelihoods", "log_likelihoods") if k in logs),
        None,
    )
    if evidence is not None:
        panels.append("evidence")
    if "motion_request" in logs:
        panels.append("request")
    ratios = {"state": 3.0, "evidence": 2.5, "request": 0.8}
    fig = Figure(figsize=(10, 2.2 + 1.3 * sum(ratios[p] for p in panels)))
    axes = fig.subplots(
        len(panels),
        1,
        sharex=True,
        squeeze=False,
        gridspec_kw={"height_ratios": [ratios[p] for p in panels]},
    )[:, 0]
    struck = fault_strike_time(sc, logs)
    isolation = summary["isolation_time_s"]
    plots.plot_diagnosis(
        axes[0],
        t,
        true_fault_state(sc, t, logs),
        believed.astype(float),
        inconclusive=inconclusive,
        fault_time=struck,
        isolation_time=isolation,
        goal_time=time_to_goal(sc, logs),
    )
    _shade_excitations(axes, summary.get("excitations", ()))
    plots.merged_legend(
        axes[0],
        loc="lower right",
        bbox_to_anchor=(1.0, 1.0),
        fontsize=8,
        ncol=3,
        frameon=False,
        borderaxespad=0.2,
    )
    for ax, panel in zip(axes[1:], panels[1:]):
        if panel == "evidence":
            plots.plot_hypothesis_leads(
                ax,
                t,
                logs[evidence],
                [fault_set_name(h) for h in HYPOTHESES],
                _BANK.decision_margin,
                _BANK.ambiguity_margin,
                true_name=fault_set_name(sc.faults.wheels),
                fault_time=struck,
                isolation_time=isolation,
                goal_time=time_to_goal(sc, logs),
            )
            ax.legend(fontsize=7, ncol=4, loc="lower right")
        else:
            ax.step(t, logs["motion_request"][:, 0], where="post", color="k", lw=1)
            plots.mark_events(ax, struck, time_to_goal(sc, logs), isolation)
            ax.set_ylabel("motion\nrequest", fontsize=8)
            ax.set_yticks([0, 1])
            ax.grid(alpha=0.3)
    for ax in axes[:-1]:
        ax.set_xlabel("")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(
        f"{sc.name}: diagnosis by the {sc.diagnosis}: {_diagnosis_verdict(sc, summary, struck)}"
    )
    fig.tight_layout()
    return fig


def _shade_excitations(axes, records):
    """Each excitation the loop asked for as a band on every panel, labelled
    on the first with its reason and motion, and on the evidence panel with
    the leading conclusion and its lead before and after."""
    for n, r in enumerate(records):
        start, end = r["start_s"], r["start_s"] + r["duration_s"]
        for ax in axes:
            ax.axvspan(
                start,
                end,
                color="tab:cyan",
                alpha=0.25,
                lw=0,
                label="excitation" if n == 0 and ax is axes[0] else None,
            )
        axes[0].annotate(
            f"{r['reason']} {r['direction']}",
            (end, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(2, -10 - 9 * (n % 3)),
            textcoords="offset points",
            fontsize=7,
            color="tab:blue",
        )
        if len(axes) > 1:
            axes[1].annotate(
                f"{r['leader_before']} +{r['lead_before']:.0f} -> "
                f"{r['leader_after']} +{r['lead_after']:.0f}",
                (end, 0.92 - 0.08 * (n % 3)),
                xycoords=("data", "axes fraction"),
                xytext=(2, 0),
                textcoords="offset points",
                fontsize=7,
                color="tab:blue",
            )


def camera_errors_figure(
    errors, period_s, title, fault_time=None, rms=None, end_time=None, goal_time=None
) -> Figure:
    fig = Figure(figsize=(10, 6))
    axes = fig.subplots(2, 1, sharex=True)
    plots.plot_camera_errors(
        axes, errors, period_s, fault_time, rms, goal_time=goal_time
    )
    if end_time is not None:
        axes[-1].set_xlim(0.0, end_time)
    valid = errors["valid"]
    fig.suptitle(f"{title} ({len(valid)} images, {int((~valid).sum())} lost)")
    fig.tight_layout()
    return fig


def scenario_figures(
    scenario: ScenarioConfig, logs: Logs, summary: dict | None = None
) -> dict[str, Figure]:
    """Every figure of a scenario run by file name (`SCENARIO_FIGURES`, and
    `CAMERA_FIGURES` when the logs hold the camera's estimates). `summary`
    puts the camera's RMS errors in its legend."""
    sc, t = scenario, logs.time
    events = {
        "fault_time": fault_strike_time(sc, logs),
        "goal_time": time_to_goal(sc, logs),
    }
    limit = sc.simulated_robot.torque_limit_Nm
    no_load = MotorCurve(sc.simulated_robot).no_load_speed
    figures = {
        "workspace.png": workspace_figure(sc, logs),
        "torques.png": signals_figure(
            t,
            logs["applied_torque"],
            _WHEELS,
            "torque [N m]",
            f"{sc.name}: applied wheel torques",
            bounds=(limit, -limit),
            bounds_label=rf"torque limit $\pm${limit:g} N m",
            **events,
        ),
        "wheel_speeds.png": signals_figure(
            t,
            logs["wheel_speeds"],
            _WHEELS,
            "wheel speed [rad/s]",
            f"{sc.name}: wheel speeds",
            bounds=(no_load, -no_load),
            bounds_label=rf"motor no-load speed $\pm${no_load:.1f} rad/s",
            **events,
        ),
        "pose.png": signals_figure(
            t,
            logs["pose"],
            ["x [m]", "y [m]", "theta [rad]"],
            "pose",
            f"{sc.name}: pose",
            **events,
        ),
        "body_velocity.png": signals_figure(
            t,
            logs["body_velocity"],
            ["u_x [m/s]", "u_y [m/s]", "w [rad/s]"],
            "body velocity",
            f"{sc.name}: body velocities",
            **events,
        ),
        "friction.png": friction_figure(
            t,
            logs["contact_forces"],
            sc.simulated_robot.friction_limit_N,
            logs["wheel_modes"],
            f"{sc.name}: contact forces",
            **events,
        ),
        "wheel_modes.png": wheel_modes_figure(
            t, logs["wheel_modes"], f"{sc.name}: wheel modes", **events
        ),
        "diagnosis.png": diagnosis_figure(sc, logs),
    }
    if "camera_pose" in logs:
        summary = summary or {}
        rms = None
        if summary.get("pose_error_rms_m") is not None:
            rms = (summary["pose_error_rms_m"], summary["heading_error_rms_rad"])
        figures["camera.png"] = camera_errors_figure(
            camera_estimate_errors(logs),
            sc.camera.sensor.period_s,
            f"{sc.name}: camera pose estimate errors",
            events["fault_time"],
            rms,
            end_time=t[-1],
            goal_time=events["goal_time"],
        )
    return figures


#: The figure of each fault-matrix case (`mecanum-ftc fault-matrix`).
FAULT_CASE_FIGURE = {
    "fault_case.png": "path, wheel speeds against the motors' no-load speed, "
    "friction use |F_i| / mu_s F_N with the slip intervals, applied torques",
}


def fault_case_figure(
    scenario: ScenarioConfig, logs: Logs, summary: dict, passed: bool | None = None
) -> Figure:
    """One fault-matrix case on one page: the path in the workspace, the
    wheel speeds against +-the no-load speed, each contact force's share of
    the friction limit (slip shaded) and the applied torques against the
    current limit; the title gives the acceptance figures (and `passed`)."""
    sc, t = scenario, logs.time
    robot = sc.simulated_robot
    events = {
        "fault_time": fault_strike_time(sc, logs),
        "goal_time": summary["time_to_goal_position_s"],
    }
    fig = Figure(figsize=(13, 9))
    ax_path, ax_speed, ax_force, ax_torque = fig.subplots(2, 2).ravel()
    plots.plot_workspace(
        ax_path,
        sc.navigation_function(0),
        logs["pose"][:, :2],
        sc.start,
        fault_position(sc, logs),
        title="path",
        grid=81,
        filled=False,
    )
    ax_path.legend(fontsize=7, loc="lower right")
    no_load = summary["motor_no_load_speed_radps"]
    plots.plot_signals(
        ax_speed,
        t,
        logs["wheel_speeds"],
        _WHEELS,
        "wheel speed [rad/s]",
        "wheel speeds",
        bounds=(no_load, -no_load),
        bounds_label=rf"no-load speed $\pm${no_load:.1f} rad/s",
        **events,
    )
    plots.plot_friction_use(
        ax_force,
        t,
        logs["contact_forces"],
        robot.friction_limit_N,
        logs["wheel_modes"],
        **events,
    )
    ax_force.set_title("friction use (shaded: a wheel slips)")
    plots.merged_legend(
        ax_force, extra=[plots.slip_legend_handle()], fontsize=7, loc="upper right"
    )
    limit = robot.torque_limit_Nm
    plots.plot_signals(
        ax_torque,
        t,
        logs["applied_torque"],
        _WHEELS,
        "torque [N m]",
        "applied torques",
        bounds=(limit, -limit),
        bounds_label=rf"current limit $\pm${limit:g} N m",
        **events,
    )
    settle = summary["settle_after_goal_s"]
    verdict = "" if passed is None else ("PASS: " if passed else "FAIL: ")
    fig.suptitle(
        f"{sc.name}: {verdict}slip {summary['slip_time_fraction']:.1%} of the "
        f"time, max |wheel speed| {summary['max_wheel_speed_radps']:.1f} rad/s, "
        + (
            "not at rest after the goal"
            if settle is None
            else f"at rest {settle:.1f} s after the goal"
        )
    )
    fig.tight_layout()
    return fig


def plant_figures(params: YoubotParameters, logs: Logs) -> dict[str, Figure]:
    """Every figure of a plant run by file name (`PLANT_FIGURES`)."""
    t = logs.time
    motion = Figure(figsize=(10, 10))
    plots.plot_motion(
        motion.subplots(4, 1, sharex=True),
        t,
        logs.signals,
        torque_limit_Nm=params.torque_limit_Nm,
    )
    motion.suptitle("plant run: motion")
    motion.tight_layout()
    path = Figure(figsize=(6, 6))
    plots.plot_path(path.subplots(), logs["pose"], logs["wheel_modes"])
    path.tight_layout()
    return {
        "friction.png": friction_figure(
            t,
            logs["contact_forces"],
            params.friction_limit_N,
            logs["wheel_modes"],
            "plant run: contact forces",
        ),
        "wheel_modes.png": wheel_modes_figure(
            t, logs["wheel_modes"], "plant run: wheel modes"
        ),
        "motion.png": motion,
        "path.png": path,
    }


def residuals_figure(
    time, signals, bands, title, decision_time=None, flags: bool = False
) -> Figure:
    """The body residuals of a diagnosis run (`signals`: its logs) with the
    decision tables' zero bands and sign thresholds over each motion
    (`bands`, one per motion used), the motion boundaries, the decision and
    (with `flags`) the first raised detection flags."""
    fig = Figure(figsize=(10, 7))
    axes = fig.subplots(3, 1, sharex=True)
    plots.plot_residuals(
        axes,
        time,
        signals["body_residuals"],
        signals["motion_index"],
        bands,
        decision_time,
        signals["flags"] if flags else None,
    )
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig
