"""Instructions per simulated second, counted by valgrind's callgrind: speed
figures that do not drift with a shared host, nor change with the machine.

    python scripts/count_instructions.py [closed_loop plant]

Each workload runs twice in a child process under callgrind, for a short and
a long duration (the same set-up and imports both times); the difference of
the two counts over the difference of the durations is printed as JSON, in
millions of instructions a simulated second. `mecanum-ftc bench` gives the
wall-clock figures (and the probes that gauge the machine); the same code
gives the same counts here on any x86-64 machine with this venv, so two
versions of the code can be compared across sessions and machines. Under
callgrind a workload runs about 50x slower. The camera loop is left out: its
counts are not repeatable (the renderer's and OpenCV's threads; a 1 s run
counted more than a 2 s one).
"""

import argparse
import json
import os
import re
import shutil
import subprocess
import sys

#: Short and long simulated durations [s] per workload; the plant's are whole
#: periods of the slip demonstration's torque profile (4 s).
DURATIONS = {
    "closed_loop": (1.0, 6.0),
    "plant": (4.0, 8.0),
}


def _run_workload(name: str, duration_s: float) -> None:
    """The workload itself (in the child process under callgrind)."""
    if name == "plant":
        from diagrams.bench import bench_plant

        bench_plant(duration_s, repeats=1)
        return
    from diagrams.closed_loop import simulate_scenario
    from diagrams.scenario import load_scenario

    scenario = load_scenario("scenario1")
    scenario.duration_s = duration_s
    simulate_scenario(scenario)


def count_instructions(name: str, duration_s: float) -> int:
    """Instructions callgrind counts for one child run of a workload."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONHASHSEED="0")
    command = [
        "valgrind",
        "--tool=callgrind",
        "--callgrind-out-file=/dev/null",
        sys.executable,
        __file__,
        "--child",
        name,
        repr(duration_s),
    ]
    done = subprocess.run(command, env=env, capture_output=True, text=True)
    match = re.search(r"Collected\s*:\s*(\d+)", done.stderr)
    if done.returncode != 0 or match is None:
        tail = "\n".join(done.stderr.splitlines()[-5:])
        raise RuntimeError(f"callgrind run of {name} ({duration_s} s) failed:\n{tail}")
    return int(match.group(1))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "workloads",
        nargs="*",
        default=["closed_loop", "plant"],
        help=f"any of {', '.join(DURATIONS)} (default: closed_loop plant)",
    )
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _run_workload(args.child[0], float(args.child[1]))
        return 0
    unknown = [w for w in args.workloads if w not in DURATIONS]
    if unknown:
        parser.error(
            f"unknown workload {unknown[0]!r}: must be one of {', '.join(DURATIONS)}"
        )
    if shutil.which("valgrind") is None:
        parser.error("valgrind is not installed (Debian: apt-get install valgrind)")
    figures = {}
    for name in args.workloads:
        short, long = DURATIONS[name]
        counts = [count_instructions(name, d) for d in (short, long)]
        figures[name] = {
            "million_instructions_per_simulated_s": round(
                (counts[1] - counts[0]) / (long - short) / 1e6, 1
            ),
            "durations_s": [short, long],
            "instructions": counts,
        }
        print(json.dumps({name: figures[name]}), file=sys.stderr, flush=True)
    print(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
