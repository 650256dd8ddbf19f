"""Arrival from anywhere: random admissible worlds, random start/goal pairs.

    python scripts/arrival_check.py --worlds 50 --seed 1 [--law certified]
    python scripts/arrival_check.py --worlds 50 --kinematic   # flow only, fast

Each world is a workspace of radius 2.5 m with 3-5 disc obstacles (radius
0.1-0.4 m) that the scenario's admissibility checks accept (obstacles apart
and inside the wall, every gap wider than the robot); per world `--goals`
goals and `--starts` starts per goal are drawn as a study draws its feasible
start/goal pairs (diagrams.study.config, at least 0.5 m apart). Worlds are
drawn from the seed, so no shipped file holds them.

Closed loop (default): scenario 1's robot and controller, fault-free, with
`controller.navigation` = `--law` ("thesis", "certified" or "both"),
ending at rest at the goal (`stop_at_rest_s: 2`) or after 60 s. A run
arrives when summary.json's reached_goal is true; it stalls when it ends at
rest (|u| < 0.01 m/s) farther than 0.1 m from the goal; it collides when
its clearance goes negative. Prints, per law: runs, arrival rate, stalls,
collisions, time-to-goal quantiles, the certified k's.

`--gates`: each world starts with a gate, two obstacles (radius 0.2-0.4 m)
whose gap is 0.71-0.8 m (the robot is 0.7 m wide), centred within 1 m of
the wall's centre at a random orientation, and adds 1-3 obstacles as
above: narrow passages, where the certified k is large.
`--approach-deceleration A`: the certified law's approach brake
(`controller.approach_deceleration_mps2`; 0: off).

`--kinematic`: the position-only flow along the descent's direction at
0.5 m/s (thesis: descent = grad phi with k = 2; certified: the log-form
field w with the certified k, plus the controller's saddle push), 1 cm
steps, counted as arrived within 2 cm of the goal within 60 s.
"""

import argparse
import copy
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from diagrams.scenario import (  # noqa: E402
    ObstacleConfig,
    WorkspaceConfig,
    load_scenario,
)
from diagrams.study.config import (  # noqa: E402
    PoseDistribution,
    Real,
    StudyConfig,
    _draw_start_goal,
)
from systems.control.navigation_controller import ControllerConfig  # noqa: E402

WORKSPACE_RADIUS_M = 2.5


def draw_gate(rng) -> list:
    """Two obstacles with a gap of 0.71-0.8 m between them."""
    r1, r2 = rng.uniform(0.2, 0.4, size=2)
    gap = rng.uniform(0.71, 0.8)
    r = math.sqrt(rng.uniform(0.0, 1.0))
    a = rng.uniform(-math.pi, math.pi)
    cx, cy = r * math.cos(a), r * math.sin(a)
    b = rng.uniform(-math.pi, math.pi)
    ux, uy = math.cos(b), math.sin(b)
    # The gap's middle at (cx, cy), the centres along (ux, uy).
    d1, d2 = gap / 2 + r1, gap / 2 + r2
    return [
        ObstacleConfig(center=[cx - d1 * ux, cy - d1 * uy], radius=float(r1)),
        ObstacleConfig(center=[cx + d2 * ux, cy + d2 * uy], radius=float(r2)),
    ]


def draw_world(rng, base, gates=False) -> WorkspaceConfig:
    """An admissible world of 3-5 obstacles (the scenario's checks); with
    `gates`, a gate (draw_gate) and 1-3 more."""
    while True:
        obstacles = draw_gate(rng) if gates else []
        n = int(rng.integers(1, 4)) if gates else int(rng.integers(3, 6))
        for _ in range(n):
            r = math.sqrt(rng.uniform(0.0, 1.0)) * (WORKSPACE_RADIUS_M - 0.5)
            a = rng.uniform(-math.pi, math.pi)
            obstacles.append(
                ObstacleConfig(
                    center=[r * math.cos(a), r * math.sin(a)],
                    radius=float(rng.uniform(0.1, 0.4)),
                )
            )
        ws = WorkspaceConfig(
            center=[0.0, 0.0], radius=WORKSPACE_RADIUS_M, obstacles=obstacles
        )
        sc = copy.deepcopy(base)
        sc.workspace = ws
        sc.start = [0.0, 0.0, 0.0]
        try:
            # Passages and containment (the goal is checked per draw).
            sc.navigation_function(0)
        except ValueError as e:
            if "start" not in str(e) and "goal" not in str(e):
                continue
        return ws


def draw_cases(args):
    base = load_scenario("scenario1")
    rng = np.random.default_rng(args.seed)
    box = Real(uniform=[-WORKSPACE_RADIUS_M, WORKSPACE_RADIUS_M])
    angle = Real(uniform=[-math.pi, math.pi])
    study = StudyConfig(
        start=PoseDistribution(box, box, angle),
        goal=PoseDistribution(box, box, angle),
        min_start_goal_distance_m=0.5,
        max_tries=1000,
    )
    cases = []
    for world in range(args.worlds):
        ws = draw_world(rng, base, args.gates)
        sc = copy.deepcopy(base)
        sc.workspace = ws
        for _ in range(args.goals):
            goal = None
            for _ in range(args.starts):
                start, g, _ = _draw_start_goal(study, base, sc, rng)
                if goal is None:
                    goal = g
                else:  # the same goal, a new start
                    while True:
                        start, _, _ = _draw_start_goal(study, base, sc, rng)
                        if math.hypot(start[0] - goal[0], start[1] - goal[1]) >= 0.5:
                            break
                cases.append((world, ws, list(start), list(goal)))
    return base, cases


def scenario_of(base, ws, start, goal, law, approach_deceleration=None):
    sc = copy.deepcopy(base)
    sc.name = "arrival"
    sc.workspace = ws
    sc.start, sc.goal = start, goal
    sc.duration_s = 60.0
    sc.stop_at_rest_s = 2.0
    sc.controller = ControllerConfig(navigation=law)
    if approach_deceleration is not None:
        sc.controller.approach_deceleration_mps2 = approach_deceleration
    return sc.validate()


def closed_loop(sc):
    from diagrams.analysis.scenario import summarize_scenario
    from diagrams.closed_loop import simulate_scenario

    run = simulate_scenario(sc)
    summary = summarize_scenario(sc, run.logs)
    v = run.logs["body_velocity"][-1]
    distance = summary["final_position_error_m"]
    stalled = (
        not summary["reached_goal"] and math.hypot(v[0], v[1]) < 0.01 and distance > 0.1
    )
    return {
        "arrived": summary["reached_goal"],
        "stalled": stalled,
        "collided": summary["collided"],
        "time_to_goal_s": summary["time_to_goal_s"],
        "k": sc.navigation_function(0).k,
        "distance_m": distance,
    }


def kinematic(sc, law, speed=0.5, step=0.01, horizon_s=60.0):
    from systems.control.navigation_controller import NavigationFunctionController
    from systems.model.mecanum_model import MecanumModel

    nf = sc.navigation_function(0)
    goal = np.array(sc.goal[:2])
    p = np.array(sc.start, dtype=float)
    p[2] = sc.goal[2]
    controller = None
    if law == "certified":
        controller = NavigationFunctionController(
            MecanumModel(sc.robot),
            sc.workspace.build(),
            sc.goal,
            sc.controller,
            allow_blocked_passages=sc.workspace.allow_blocked_passages,
        )
    t, closest = 0.0, math.inf
    while t < horizon_s:
        if np.hypot(*(p[:2] - goal)) < 0.02:
            return {"arrived": True, "time_to_goal_s": t, "collided": closest < 0}
        if law == "certified":
            d = controller._certified_demand(nf, 1.0, p, 1.0, 0.0, 0.0, 0.0, 0.0)
            v = np.array(d[3:5])  # u_d at heading 0: world = body
        else:
            v = -nf.gradient(p)[:2]
        n = np.hypot(*v)
        if n < 1e-300:
            break
        p[:2] += step * v / n
        closest = min(closest, nf.clearance(p))
        t += step / speed
    return {"arrived": False, "time_to_goal_s": None, "collided": closest < 0}


def report(law, rows):
    n = len(rows)
    arrived = sum(r["arrived"] for r in rows)
    times = [r["time_to_goal_s"] for r in rows if r["time_to_goal_s"] is not None]
    q = np.quantile(times, [0.1, 0.5, 0.9, 1.0]) if times else [math.nan] * 4
    line = (
        f"{law}: {n} runs, arrived {arrived} ({100.0 * arrived / max(n, 1):.1f} %), "
        f"stalls {sum(r.get('stalled', False) for r in rows)}, "
        f"collisions {sum(r['collided'] for r in rows)}, time to goal "
        f"p10/p50/p90/max {q[0]:.1f}/{q[1]:.1f}/{q[2]:.1f}/{q[3]:.1f} s"
    )
    ks = [r["k"] for r in rows if "k" in r]
    if ks:
        values, counts = np.unique(ks, return_counts=True)
        line += ", k: " + ", ".join(
            f"{v:g} x{c}" for v, c in zip(values, counts, strict=True)
        )
    print(line, flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", type=int, default=50)
    parser.add_argument("--goals", type=int, default=2)
    parser.add_argument("--starts", type=int, default=2)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--law", choices=("thesis", "certified", "both"), default="both"
    )
    parser.add_argument("--gates", action="store_true")
    parser.add_argument("--approach-deceleration", type=float, default=None)
    parser.add_argument("--kinematic", action="store_true")
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args()
    base, cases = draw_cases(args)
    laws = ("thesis", "certified") if args.law == "both" else (args.law,)
    for law in laws:
        rows, begun = [], time.perf_counter()
        for i, (world, ws, start, goal) in enumerate(cases):
            sc = scenario_of(base, ws, start, goal, law, args.approach_deceleration)
            row = kinematic(sc, law) if args.kinematic else closed_loop(sc)
            rows.append(row)
            if (i + 1) % 25 == 0:
                report(f"{law} (so far)", rows)
            if args.verbose or not (row["arrived"] and not row["collided"]):
                print(
                    f"  {law} case {i} (world {world}) start {start} goal {goal}: {row}"
                )
        report(law, rows)
        print(f"  ({time.perf_counter() - begun:.0f} s wall)", flush=True)


if __name__ == "__main__":
    main()
