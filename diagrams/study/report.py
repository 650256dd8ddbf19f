"""A study's report, from its Parquet rows alone: `study_summary.json` and
figures (success by fault set and kind with 95 % Wilson intervals, delays,
slip and wheel-speed distributions, start positions by outcome)."""

import math
import os

import numpy as np
from matplotlib.figure import Figure

from diagrams.output import write_json
from diagrams.study.runner import read_rows, total_elapsed_s

#: z of a two-sided 95 % interval.
Z95 = 1.959963984540054

FIGURES = {
    "study_success.png": "success rate by fault set, 95 % Wilson intervals",
    "study_distributions.png": "time to goal, isolation delay, slip fraction "
    "and max wheel speed",
    "study_starts.png": "start positions coloured by outcome",
}


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def succeeded(row) -> bool:
    """Reached the goal without a collision."""
    return (
        row.get("status") == "ok"
        and bool(row.get("reached_goal"))
        and not row.get("collided")
    )


def fault_time(row) -> float | None:
    """When the run's faults struck [s] (the summary's
    faults.strike_time_s); None if they did not strike within the run.
    (Rows written before the summary recorded the strike: the drawn
    fault_time_s.)"""
    if "faults.strike_time_s" in row:
        return row["faults.strike_time_s"]
    return row.get("fault_time_s")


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


def _quantiles(values) -> dict:
    values = np.asarray([v for v in values if v is not None and math.isfinite(v)])
    if values.size == 0:
        return {"n": 0}
    q = np.quantile(values, [0.5, 0.95])
    return {
        "n": int(values.size),
        "p50": float(q[0]),
        "p95": float(q[1]),
        "max": float(values.max()),
    }


def isolation_delay(row) -> float | None:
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
    return {
        "runs": len(rows),
        "status": {
            s: sum(1 for r in rows if r.get("status") == s)
            for s in sorted({r.get("status") for r in rows})
        },
        "success": _rate(rows, succeeded),
        "success_by": by,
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


def plot_starts(ax, rows):
    colours = {"success": "tab:green", "failure": "tab:red", "error": "tab:purple"}
    for outcome, colour in colours.items():
        pts = [
            (r["start_x"], r["start_y"])
            for r in rows
            if "start_x" in r
            and r.get("start_x") is not None
            and _outcome(r) == outcome
        ]
        if pts:
            xy = np.array(pts)
            ax.scatter(
                xy[:, 0], xy[:, 1], s=8, c=colour, label=f"{outcome} ({len(pts)})"
            )
    ax.set_aspect("equal")
    ax.set_xlabel("start x [m]")
    ax.set_ylabel("start y [m]")
    ax.legend(fontsize=8)
    return ax


def _outcome(row) -> str:
    if row.get("status") != "ok":
        return "error"
    return "success" if succeeded(row) else "failure"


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
    fig = Figure(figsize=(6, 6), layout="constrained")
    plot_starts(fig.subplots(), rows)
    fig.savefig(os.path.join(out_dir, "study_starts.png"), dpi=110)
    return summary
