"""A seeded fuzz of wheel faults struck while the robot moves.

    python scripts/fault_fuzz.py --runs 500 --seed 0 [--workers 2]

Each run is one sample of a study (``diagrams.study.config.sample_scenario``):
scenario 1's closed loop in the thesis's world or in one of two other
admissible worlds, a random feasible start and goal, one wheel (locked, lost
or partial, effectiveness 0.3-0.7) or two wheels (lost or partial) failing
at a random time 0.5-3 s into the motion, the oracle or the hypothesis bank
in the loop, simulated until a few seconds after the fault. Run (seed, k)
is sample k of the fuzz study of that seed: a failure is reproduced with
``--seed S --first k --runs 1``.

A run fails when the simulation does not reach its end: a Drake assertion
(which reaches Python as SystemExit, see NOTES) is an "abort", any other
exception an "error". Prints a summary (runs, aborts, errors, the failing
runs, collisions: runs whose robot disc touched an obstacle or the wall,
and arrivals at the goal) and exits 1 if any run failed.

``--duration 40`` runs each sample that long (ending 2 s after the robot
rests at its goal) instead of a few seconds past the fault, long enough to
arrive; ``--no-safety-filter`` switches the controller's safety filter off
(systems.control.safety_filter) to compare:

    python scripts/fault_fuzz.py --runs 150 --duration 40 [--no-safety-filter]
"""

import argparse
import json
import os
import sys
import time
import traceback

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from diagrams.scenario import ObstacleConfig  # noqa: E402
from diagrams.study.config import (  # noqa: E402
    FaultDistribution,
    PoseDistribution,
    Real,
    StudyConfig,
)

#: Simulated seconds after the fault time.
HORIZON_S = 2.5


def _disks(*disks):
    return [ObstacleConfig(center=[x, y], radius=r) for x, y, r in disks]


#: The worlds (inside scenario 1's wall, radius 2.5 m): the thesis's two
#: obstacles, then three and four disks with passages wider than the robot.
WORLDS = [
    _disks((-0.6, 1.2, 0.1), (0.4, 0.1, 0.2)),
    _disks((-1.0, 0.8, 0.3), (1.0, 0.6, 0.25), (0.0, -1.0, 0.35)),
    _disks((-1.2, -0.6, 0.25), (1.1, -0.9, 0.3), (0.2, 1.3, 0.3), (0.0, -0.1, 0.2)),
]

_PAIRS = [[1, 2], [1, 3], [1, 4], [2, 3], [2, 4], [3, 4]]


def fuzz_study(seed: int) -> StudyConfig:
    """The study whose samples are the fuzz's runs."""
    uniform = {"uniform": [-2.0, 2.0]}
    heading = {"uniform": [-3.14159, 3.14159]}

    def pose():
        return PoseDistribution(
            x=Real(**uniform), y=Real(**uniform), theta=Real(**heading)
        )

    return StudyConfig(
        name="fault-fuzz",
        seed=seed,
        start=pose(),
        goal=pose(),
        min_start_goal_distance_m=1.0,
        max_tries=200,
        obstacle_layouts=WORLDS,
        faults=FaultDistribution(
            # Single wheels twice: about as many single as double faults.
            sets=[[1], [2], [3], [4]] * 2 + _PAIRS,
            kinds=["locked", "loss", "partial"],
            time_s=Real(uniform=[0.5, 3.0]),
            effectiveness=Real(uniform=[0.3, 0.7]),
        ),
        diagnosis=["oracle", "bank"],
    ).validate()


def fuzz_scenario(
    seed: int, index: int, duration_s: float | None = None, safety_filter=True
):
    """Run `index` of the fuzz of `seed`: (ScenarioConfig, drawn parameters).
    `duration_s` None: until HORIZON_S past the fault; else that long,
    ending 2 s after the robot rests at its goal."""
    import dataclasses

    from diagrams.scenario import load_scenario
    from diagrams.study.config import sample_scenario

    scenario, drawn = sample_scenario(
        fuzz_study(seed), load_scenario("scenario1"), index
    )
    if duration_s is None:
        scenario.duration_s = scenario.faults.time_s + HORIZON_S
    else:
        scenario.duration_s = duration_s
        scenario.stop_at_rest_s = 2.0
    if not safety_filter:
        scenario.controller = dataclasses.replace(
            scenario.controller_config(), safety_filter=False
        )
    return scenario.validate(), drawn


def run_one(
    seed: int, index: int, duration_s: float | None = None, safety_filter=True
) -> dict:
    """One fuzz run; never raises (a Drake abort included)."""
    from diagrams.analysis.scenario import time_to_goal
    from diagrams.closed_loop import simulate_scenario

    scenario, drawn = fuzz_scenario(seed, index, duration_s, safety_filter)
    row = {"seed": seed, "index": index, **drawn}
    start = time.perf_counter()
    try:
        # AdvanceTo(duration_s) either returns there or raises.
        run = simulate_scenario(scenario)
        nf = scenario.navigation_function(0)
        clearance = min(nf.clearance(p[:2]) for p in run.logs["pose"])
        row.update(
            status="ok",
            last_sample_s=float(run.logs.time[-1]),
            min_clearance_m=float(clearance),
            collided=bool(clearance < 0.0),
            time_to_goal_s=time_to_goal(scenario, run.logs),
        )
    except SystemExit as e:  # a DRAKE_DEMAND failure
        row.update(status="abort", error=f"SystemExit: {e}")
    except Exception as e:
        row.update(
            status="error",
            error=f"{type(e).__name__}: {e}",
            traceback=traceback.format_exc(limit=4),
        )
    row["wall_time_s"] = time.perf_counter() - start
    return row


def fuzz(
    runs: int,
    seed: int = 0,
    first: int = 0,
    workers: int = 2,
    duration_s: float | None = None,
    safety_filter: bool = True,
) -> dict:
    """Runs `runs` fuzz runs (indices first..first+runs-1) on `workers`
    processes; returns the summary."""
    from diagrams.parallel import run_calls

    calls = [
        (run_one, (seed, k, duration_s, safety_filter))
        for k in range(first, first + runs)
    ]
    start = time.perf_counter()
    rows = run_calls(calls, workers=workers, echo=lambda *a, **k: None)
    wall = time.perf_counter() - start
    failed = [r for r in rows if r["status"] != "ok"]
    return {
        "runs": len(rows),
        "seed": seed,
        "aborts": sum(r["status"] == "abort" for r in rows),
        "errors": sum(r["status"] == "error" for r in rows),
        "safety_filter": safety_filter,
        "collisions": sum(bool(r.get("collided")) for r in rows),
        "arrived": sum(r.get("time_to_goal_s") is not None for r in rows),
        "collided_runs": [
            {
                k: r.get(k)
                for k in (
                    "index",
                    "min_clearance_m",
                    "fault_set",
                    "fault_kind",
                    "obstacle_layout",
                    "diagnosis",
                )
            }
            for r in rows
            if r.get("collided")
        ],
        "by_kind": _count(rows, "fault_kind"),
        "failures": [
            {
                k: r.get(k)
                for k in (
                    "index",
                    "status",
                    "error",
                    "fault_set",
                    "fault_kind",
                    "fault_time_s",
                    "obstacle_layout",
                    "diagnosis",
                )
            }
            for r in failed
        ],
        "wall_time_s": round(wall, 1),
        # index: (min clearance [m], time to goal [s] or None)
        "per_run": {
            r["index"]: (r.get("min_clearance_m"), r.get("time_to_goal_s"))
            for r in rows
        },
    }


def _count(rows, key):
    counts = {}
    for r in rows:
        counts[r[key]] = counts.get(r[key], 0) + 1
    return counts


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--first", type=int, default=0, help="index of the first run")
    parser.add_argument(
        "--workers", type=int, default=2, help="processes (1: in this one)"
    )
    parser.add_argument(
        "--duration", type=float, default=None, help="simulated seconds per run"
    )
    parser.add_argument("--no-safety-filter", action="store_true")
    args = parser.parse_args(argv)
    summary = fuzz(
        args.runs,
        args.seed,
        args.first,
        args.workers,
        args.duration,
        not args.no_safety_filter,
    )
    print(json.dumps(summary, indent=2))
    return 1 if summary["aborts"] or summary["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
