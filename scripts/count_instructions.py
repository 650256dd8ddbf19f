"""Instructions per simulated second, counted by valgrind's callgrind: speed
figures that do not drift with a shared host, nor change with the machine.

    python scripts/count_instructions.py [closed_loop plant]

The count itself is `diagrams.bench.instructions_per_simulated_s` (which
`mecanum-ftc bench` also reports, next to the real-time factors): each
workload runs twice in a child process under callgrind, for a short and a
long duration; the difference of the two counts over the difference of the
durations is printed as JSON, in millions of instructions a simulated
second. This script runs the count alone, for the workloads named.
"""

import argparse
import json
import sys

from diagrams.bench import (
    INSTRUCTION_DURATIONS,
    NO_VALGRIND,
    instructions_per_simulated_s,
)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "workloads",
        nargs="*",
        default=list(INSTRUCTION_DURATIONS),
        help=f"any of {', '.join(INSTRUCTION_DURATIONS)} (default: closed_loop plant)",
    )
    args = parser.parse_args(argv)
    unknown = [w for w in args.workloads if w not in INSTRUCTION_DURATIONS]
    if unknown:
        parser.error(
            f"unknown workload {unknown[0]!r}: must be one of "
            f"{', '.join(INSTRUCTION_DURATIONS)}"
        )
    figures = instructions_per_simulated_s(
        args.workloads, echo=lambda f: print(json.dumps(f), file=sys.stderr, flush=True)
    )
    if "unavailable" in figures:
        parser.error(NO_VALGRIND)
    print(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
