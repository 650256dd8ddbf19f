"""A study's report, from its folder alone (its Parquet rows, study.yaml and
base_scenario.yaml): `study_summary.json` (success rates with 95 % Wilson
intervals, each run's `outcome` counted by obstacle layout and by fault
set, the stalled runs' final distances to goal, diagnosis accuracy,
delays, slip, wheel speeds) and the figures of `FIGURES`. The outcome is
computed from the row, so the folders of older studies report too."""

import math
import os

import numpy as np
from matplotlib.figure import Figure

from diagrams.output import write_json
from diagrams.study.config import BASE_LAYOUT
from diagrams.study.runner import read_rows, total_elapsed_s

#: z of a two-sided 95 % interval.
Z95 = 1.959963984540054

FIGURES = {
    "study_success.png": "success rate by fault set, 95 % Wilson intervals",
    "study_distributions.png": "time to goal, isolation delay, slip fraction "
    "and max wheel speed",
    "study_failures.png": "one panel per obstacle layout: its wall and "
    "obstacles (dashed: inflated by the robot radius), and the start, goal "
    "and final position of each run that did not arrive, by outcome",
}


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    # It holds p (exactly; in floating point 1.0 came out as 1 - 1e-16 for
    # n of n, and the success plot's error bar went negative).
    return (max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half)))


#: A run's outcome (`outcome`), in the report's order, with what it means.
OUTCOMES = {
    "arrived": "reached its goal (kept within the tolerances to the end) "
    "without a collision",
    "stalled": "ran without a collision but ended away from its goal: at rest "
    "short of it, or its duration over",
    "collided": "touched an obstacle or the wall (whether it reached its goal or not)",
    "failed": "the run raised an error (status failed)",
    "timed_out": "stopped by the study's timeout_s of wall time (status timeout)",
    "infeasible": "no feasible start/goal pair was drawn (status infeasible)",
}
#: The outcome of a run whose row has each status but "ok".
_NOT_OK = {"failed": "failed", "timeout": "timed_out", "infeasible": "infeasible"}


def outcome(row) -> str:
    """The run's outcome, one of `OUTCOMES`: by its status, and for a run
    that is ok, collided before arrived (a run that reaches its goal through
    an obstacle did not succeed), else stalled. ValueError for a status a
    study does not write."""
    status = row.get("status")
    if status in _NOT_OK:
        return _NOT_OK[status]
    if status != "ok":
        raise ValueError(
            f"study row {row.get('sample')}: status {status!r} is not one of "
            f"ok, {', '.join(_NOT_OK)}"
        )
    if row.get("collided"):
        return "collided"
    return "arrived" if row.get("reached_goal") else "stalled"


def succeeded(row) -> bool:
    """Reached the goal without a collision (`outcome` "arrived")."""
    return outcome(row) == "arrived"


def layout_name(layout) -> str:
    """A sample's `obstacle_layout` as the report names it: its number, or
    "base" (the base scenario's obstacles), "unknown" when not drawn."""
    if layout is None:
        return "unknown"
    return "base" if int(layout) == BASE_LAYOUT else str(int(layout))


def fault_time(row) -> float | None:
    """When the run's faults struck [s] (the summary's
    faults.strike_time_s); None if they did not strike within the run.
    (Rows written before the summary recorded the strike: the drawn
    fault_time_s.)"""
    t = (
        row["faults.strike_time_s"]
        if "faults.strike_time_s" in row
        else row.get("fault_time_s")
    )
    # Rows read back from Parquet hold NaN where the run wrote None.
    return None if t is None or (isinstance(t, float) and math.isnan(t)) else t


def fault_after_arrival(row) -> bool:
    """A fault that struck once the robot was at its goal, or not at all
    in a run that reached it (the run ended at rest first): at rest the
    wheels carry (almost) no torque, so no pose measurement can show it."""
    arrival = row.get("time_to_goal_s")
    if (
        row.get("fault_set") in (None, "none")
        or arrival is None
        or not math.isfinite(arrival)
    ):
        return False
    struck = fault_time(row)
    return struck is None or struck >= arrival


def diagnosis_correct(row) -> bool | None:
    """For a run with a diagnosis in the loop: did it end believing the true
    fault set (and not inconclusive)? The true set is none where the faults
    never struck (a robot that stalled short of their progress share). None
    for oracle runs, failed runs and faults after arrival
    (`fault_after_arrival`: not observable)."""
    if row.get("diagnosis") == "oracle" or row.get("status") != "ok":
        return None
    if fault_after_arrival(row):
        return None
    if row.get("diagnosis.outcome") == "inconclusive":
        return False
    healthy = row.get("fault_set") in (None, "none") or fault_time(row) is None
    true = "" if healthy else row["fault_set"].replace("+", ",")
    return (row.get("diagnosis.isolated_wheels") or "") == true


def _rate(rows, predicate) -> dict:
    n = len(rows)
    k = sum(1 for r in rows if predicate(r))
    lo, hi = wilson_interval(k, n)
    return {
        "n": n,
        "successes": k,
        "rate": k / n if n else math.nan,
        "wilson95": [lo, hi],
    }


def _quantiles(values, levels=(50, 95)) -> dict:
    """n, the percentiles `levels` (p50, p95 ...) and the max of the finite
    `values` (None ones left out); {"n": 0} when there are none."""
    values = np.asarray([v for v in values if v is not None and math.isfinite(v)])
    if values.size == 0:
        return {"n": 0}
    q = np.percentile(values, levels)
    return {
        "n": int(values.size),
        **{f"p{level:g}": float(v) for level, v in zip(levels, q)},
        "max": float(values.max()),
    }


def count_outcomes(rows) -> dict:
    """{outcome: runs} over `rows`, every outcome of `OUTCOMES` (0 too)."""
    counts = dict.fromkeys(OUTCOMES, 0)
    for r in rows:
        counts[outcome(r)] += 1
    return counts


def outcomes_by(rows, key) -> dict:
    """{group: `count_outcomes`} for each value of the column `key`
    (obstacle_layout by `layout_name`, others as strings; "unknown" when
    the row has none)."""
    name = layout_name if key == "obstacle_layout" else _group_name
    groups = {}
    for r in rows:
        groups.setdefault(name(r.get(key)), []).append(r)
    return {g: count_outcomes(groups[g]) for g in sorted(groups, key=_natural)}


def _group_name(value) -> str:
    return "unknown" if value is None else str(value)


def _natural(name: str):
    """Groups in a readable order: numbers by value, before names."""
    try:
        return (0, int(name), "")
    except ValueError:
        return (1, 0, name)


def isolation_delay(row) -> float | None:
    """From the strike to the isolation of the set the run ended with (the
    first isolation in rows that did not record revisions)."""
    t = row.get("diagnosis.final_isolation_time_s")
    if t is None or (isinstance(t, float) and math.isnan(t)):
        t = row.get("diagnosis.isolation_time_s")
    struck = fault_time(row)
    if t is None or struck is None or row.get("fault_set") == "none":
        return None
    return t - struck


def summarize_study(rows, elapsed_s=math.nan) -> dict:
    ok = [r for r in rows if r.get("status") == "ok"]
    by = {}
    for key in ("fault_set", "fault_kind", "diagnosis"):
        groups = sorted({r.get(key) for r in rows if r.get(key) is not None}, key=str)
        by[key] = {
            str(g): _rate([r for r in rows if r.get(key) == g], succeeded)
            for g in groups
        }
    diagnosed = [r for r in rows if diagnosis_correct(r) is not None]
    stalled = [r for r in rows if outcome(r) == "stalled"]
    return {
        "runs": len(rows),
        "status": {
            s: sum(1 for r in rows if r.get("status") == s)
            for s in sorted({r.get("status") for r in rows})
        },
        "success": _rate(rows, succeeded),
        "success_by": by,
        "outcomes": count_outcomes(rows),
        "outcomes_by": {
            key: outcomes_by(rows, key) for key in ("obstacle_layout", "fault_set")
        },
        "stalled_final_distance_m": _quantiles(
            (r.get("final_position_error_m") for r in stalled), (5, 25, 50, 75, 95)
        ),
        "diagnosis": {
            "runs": len(diagnosed),
            "accuracy": _rate(diagnosed, diagnosis_correct),
            "inconclusive": _rate(
                diagnosed, lambda r: r.get("diagnosis.outcome") == "inconclusive"
            ),
            "isolation_delay_s": _quantiles(isolation_delay(r) for r in diagnosed),
            "faults_after_arrival": sum(
                1
                for r in rows
                if r.get("diagnosis") != "oracle" and fault_after_arrival(r)
            ),
        },
        "time_to_goal_s": _quantiles(r.get("time_to_goal_s") for r in ok),
        "slip_time_fraction": _quantiles(r.get("slip_time_fraction") for r in ok),
        "max_wheel_speed_radps": _quantiles(r.get("max_wheel_speed_radps") for r in ok),
        "run_wall_time_s": _quantiles(r.get("run_wall_time_s") for r in rows),
        "ended": {
            e: sum(1 for r in ok if r.get("ended", "duration") == e)
            for e in sorted({r.get("ended", "duration") for r in ok})
        },
        "sim_time_s": {
            "total": float(sum(r.get("sim_time_s") or 0.0 for r in ok)),
            **_quantiles(r.get("sim_time_s") for r in ok),
        },
        "elapsed_s": elapsed_s,
    }


def plot_success(ax, summary, key="fault_set"):
    groups = summary["success_by"][key]
    names = list(groups)
    rate = np.array([groups[g]["rate"] for g in names])
    lo = np.array([groups[g]["wilson95"][0] for g in names])
    hi = np.array([groups[g]["wilson95"][1] for g in names])
    x = np.arange(len(names))
    ax.bar(x, rate, color="tab:blue", alpha=0.6, label="success rate")
    ax.errorbar(
        x,
        rate,
        yerr=[rate - lo, hi - rate],
        fmt="none",
        ecolor="k",
        capsize=3,
        label="95 % Wilson interval",
    )
    for k, g in enumerate(names):
        ax.text(k, 0.02, f"n={groups[g]['n']}", ha="center", fontsize=7, rotation=90)
    ax.set_xticks(x, names, rotation=45)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel(key.replace("_", " "))
    ax.set_ylabel("reached goal, no collision")
    ax.legend(loc="lower right", fontsize=8)
    return ax


def plot_histogram(ax, values, label, unit):
    values = [v for v in values if v is not None and math.isfinite(v)]
    if values:
        ax.hist(values, bins=30, color="tab:gray")
    ax.set_xlabel(f"{label} [{unit}]" if unit else label)
    ax.set_ylabel("runs")
    return ax


#: The colour of each outcome in the figures.
OUTCOME_COLOURS = {
    "arrived": "tab:green",
    "stalled": "tab:orange",
    "collided": "tab:red",
    "failed": "tab:purple",
    "timed_out": "tab:brown",
    "infeasible": "tab:gray",
}


def study_world(out_dir):
    """The study's world from its folder (study.yaml, base_scenario.yaml):
    (layouts, workspace, robot_radius): `diagrams.study.config.study_layouts`,
    the base scenario's WorkspaceConfig (its wall) and the radius [m] by
    which the navigation inflates obstacles and wall."""
    from diagrams.scenario import ScenarioConfig
    from diagrams.study.config import StudyConfig, study_layouts
    from diagrams.study.runner import BASE_FILE, STUDY_FILE
    from systems.model.validation import load_yaml_typed

    study = load_yaml_typed(StudyConfig, filename=os.path.join(out_dir, STUDY_FILE))
    base = load_yaml_typed(ScenarioConfig, filename=os.path.join(out_dir, BASE_FILE))
    return study_layouts(study, base), base.workspace, base.robot.robot_radius_m


def plot_world(ax, workspace, obstacles, robot_radius):
    """The wall and `obstacles` (ObstacleConfig), each with its boundary
    inflated by `robot_radius` dashed (where the robot's centre cannot go);
    the circles' gid: "wall", "inflated wall", "obstacle", "inflated
    obstacle"."""
    from matplotlib.patches import Circle

    c, r = workspace.center, workspace.radius
    ax.add_patch(Circle(c, r, fill=False, color="k", lw=1.5, gid="wall"))
    ax.add_patch(
        Circle(
            c,
            r - robot_radius,
            fill=False,
            color="0.45",
            lw=0.8,
            ls="--",
            gid="inflated wall",
        )
    )
    for o in obstacles:
        ax.add_patch(
            Circle(o.center, o.radius, fc="0.75", ec="k", lw=1.0, gid="obstacle")
        )
        ax.add_patch(
            Circle(
                o.center,
                o.radius + robot_radius,
                fill=False,
                color="0.45",
                lw=0.8,
                ls="--",
                gid="inflated obstacle",
            )
        )
    margin = 0.1 * r
    ax.set_xlim(c[0] - r - margin, c[0] + r + margin)
    ax.set_ylim(c[1] - r - margin, c[1] + r + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return ax


def plot_failed_runs(ax, rows):
    """Each run of `rows` that did not arrive (`outcome`): its start (o),
    goal (*) and final position (x, when the run has one), coloured by
    outcome; a thin line from the start to the final position and a dotted
    one on to the goal (straight to the goal when there is no final
    position). Returns {outcome: runs drawn}."""
    drawn = {}
    for r in rows:
        o = outcome(r)
        if o == "arrived" or r.get("start_x") is None or r.get("goal_x") is None:
            continue
        drawn[o] = drawn.get(o, 0) + 1
        colour = OUTCOME_COLOURS[o]
        start, goal = (r["start_x"], r["start_y"]), (r["goal_x"], r["goal_y"])
        final = None
        if r.get("final_x_m") is not None:
            final = (r["final_x_m"], r["final_y_m"])
        via = final or start
        if final is not None:
            ax.plot(*zip(start, final), color=colour, lw=0.7, alpha=0.8)
            ax.plot(*final, "x", color=colour, ms=6, mew=1.5)
        ax.plot(*zip(via, goal), color=colour, lw=0.7, ls=":", alpha=0.8)
        ax.plot(*start, "o", mfc="none", mec=colour, ms=5, mew=1.2)
        ax.plot(*goal, "*", color=colour, ms=8)
    return drawn


def plot_failures(fig, rows, layouts, workspace, robot_radius):
    """One panel per obstacle layout (`study_world`): its world
    (`plot_world`) and the runs drawn with it that did not arrive
    (`plot_failed_runs`); a legend of outcomes and markers below. Returns
    the panels, in the order of `layouts`."""
    from matplotlib.lines import Line2D

    n = len(layouts)
    columns = min(3, n)
    grid = fig.subplots(math.ceil(n / columns), columns, squeeze=False)
    panels = list(grid.ravel()[:n])
    for ax in grid.ravel()[n:]:
        fig.delaxes(ax)
    totals = dict.fromkeys(OUTCOMES, 0)
    for ax, (k, obstacles) in zip(panels, layouts.items()):
        name = layout_name(k)
        mine = [r for r in rows if layout_name(r.get("obstacle_layout")) == name]
        plot_world(ax, workspace, obstacles, robot_radius)
        for o, c in plot_failed_runs(ax, mine).items():
            totals[o] += c
        counts = count_outcomes(mine)
        failed = ", ".join(
            f"{c} {o}" for o, c in counts.items() if c and o != "arrived"
        )
        title = "base scenario's obstacles" if name == "base" else f"layout {name}"
        ax.set_title(
            f"{title} ({len(obstacles)} obstacles): {counts['arrived']}/{len(mine)} "
            f"arrived\n{failed or 'no failed runs'}",
            fontsize=9,
        )
    handles = [
        Line2D([], [], color=OUTCOME_COLOURS[o], lw=3, label=f"{o} ({totals[o]})")
        for o in OUTCOMES
        if totals[o] and o != "arrived"
    ] + [
        Line2D([], [], ls="none", marker="o", mfc="none", mec="k", label="start"),
        Line2D([], [], ls="none", marker="*", color="k", ms=8, label="goal"),
        Line2D(
            [], [], ls="none", marker="x", color="k", mew=1.5, label="final position"
        ),
        Line2D(
            [],
            [],
            color="0.45",
            lw=0.8,
            ls="--",
            label=f"inflated by the robot radius {robot_radius:g} m",
        ),
    ]
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncols=min(3 if columns == 1 else 5, len(handles)),
        fontsize=8,
    )
    return panels


def failures_figure(out_dir, rows, make_figure=Figure):
    """study_failures.png of the study in `out_dir` (`plot_failures` of
    `rows` over the layouts of `study_world`), sized for its panels;
    `make_figure` (Figure, or pyplot.figure in a notebook) makes it."""
    layouts, workspace, robot_radius = study_world(out_dir)
    columns = min(3, len(layouts))
    fig = make_figure(
        figsize=(max(6.0, 4.2 * columns), 4.4 * math.ceil(len(layouts) / columns) + 1),
        layout="constrained",
    )
    plot_failures(fig, rows, layouts, workspace, robot_radius)
    fig.suptitle(
        f"{os.path.basename(os.path.abspath(out_dir))}: the runs that did not "
        "arrive, by obstacle layout"
    )
    return fig


def write_study_report(out_dir) -> dict:
    rows = read_rows(out_dir)
    summary = summarize_study(rows, total_elapsed_s(out_dir))
    write_json(os.path.join(out_dir, "study_summary.json"), summary)
    fig = Figure(figsize=(10, 4), layout="constrained")
    a, b = fig.subplots(1, 2, width_ratios=[3, 1])
    plot_success(a, summary, "fault_set")
    plot_success(b, summary, "fault_kind")
    fig.suptitle(f"{os.path.basename(os.path.abspath(out_dir))}: success rate")
    fig.savefig(os.path.join(out_dir, "study_success.png"), dpi=110)
    ok = [r for r in rows if r.get("status") == "ok"]
    fig = Figure(figsize=(10, 6), layout="constrained")
    axes = fig.subplots(2, 2).ravel()
    plot_histogram(axes[0], [r.get("time_to_goal_s") for r in ok], "time to goal", "s")
    plot_histogram(axes[1], [isolation_delay(r) for r in ok], "isolation delay", "s")
    plot_histogram(
        axes[2], [r.get("slip_time_fraction") for r in ok], "slip time fraction", ""
    )
    plot_histogram(
        axes[3],
        [r.get("max_wheel_speed_radps") for r in ok],
        "max |wheel speed|",
        "rad/s",
    )
    fig.savefig(os.path.join(out_dir, "study_distributions.png"), dpi=110)
    fig = failures_figure(out_dir, rows)
    fig.savefig(os.path.join(out_dir, "study_failures.png"), dpi=110)
    return summary
