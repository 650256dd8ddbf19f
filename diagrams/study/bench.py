"""Study throughput in this process (`--workers 1`) and on N process
workers (a script, not a test):

    python -m diagrams.study.bench [--study quick] [--runs 60] [--workers 2]

prints JSON with runs per second for each and their ratio (the cluster's
start-up is included, so few runs understate the ratio). Run it on an
otherwise idle machine: the ratio measures how well the workers use the
cores, and other load on them lowers it.
"""

import argparse
import json
import tempfile
import time

from diagrams.study.config import load_study
from diagrams.study.runner import execute


def throughput(study, base, workers: int, runs: int) -> float:
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        execute(
            study,
            base,
            out + "/s",
            workers=workers,
            limit=runs,
            progress=False,
            echo=lambda *a, **k: None,
        )
        return runs / (time.perf_counter() - start)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--study", default="quick")
    parser.add_argument("--runs", type=int, default=60)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    study, base = load_study(args.study)
    study.samples = max(study.samples, args.runs)
    one = throughput(study, base, 1, args.runs)
    many = throughput(study, base, args.workers, args.runs)
    print(
        json.dumps(
            {
                "study": study.name,
                "runs": args.runs,
                "runs_per_s_1_worker": one,
                f"runs_per_s_{args.workers}_workers": many,
                "speed_up": many / one,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
