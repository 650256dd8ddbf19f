"""`mecanum-ftc study`: argument definitions and the command."""

import json
import os
import sys
import time

from diagrams.parallel import add_cluster_arguments, cluster_options


def add_parser(sub, parents=()):
    study = sub.add_parser(
        "study",
        parents=list(parents),
        help="run a Monte Carlo study (a study YAML or a shipped name: quick, "
        "robustness) on Dask; one Parquet row per run in DIR/rows.parquet, then "
        "study_summary.json and figures",
    )
    study.add_argument("study", help="study YAML file or shipped name")
    study.add_argument("--out", required=True, help="output folder")
    add_cluster_arguments(study, one_in_process=True)
    study.add_argument(
        "--resume",
        action="store_true",
        help="continue the study in --out, skipping completed samples",
    )
    study.add_argument("--limit", type=int, metavar="N", help="run only samples 0..N-1")
    study.add_argument(
        "--sample",
        type=int,
        metavar="I",
        help="run sample I alone and write its full simulate output to --out",
    )
    study.add_argument("--quiet", action="store_true", help="no progress bar")
    # The study checks --out itself: --resume continues in a non-empty folder.
    study.set_defaults(func=run, check_out=False)
    return study


def run(args) -> int:
    from diagrams.interrupt import EXIT_INTERRUPTED, stop_on_sigint
    from diagrams.output import check_output_directory, output_directory
    from diagrams.study import runner
    from diagrams.study.config import load_study, sample_scenario
    from diagrams.study.report import write_study_report

    study, base = load_study(args.study)
    if args.limit is not None and args.limit < 1:
        raise ValueError(f"--limit must be >= 1; got {args.limit}")
    cluster = cluster_options(args)
    if args.sample is not None:
        if not 0 <= args.sample < study.samples:
            raise ValueError(
                f"--sample must be in 0..{study.samples - 1}; got {args.sample}"
            )
        from diagrams.closed_loop import simulate_scenario
        from diagrams.report import write_scenario_run

        check_output_directory(args.out)
        scenario, drawn = sample_scenario(study, base, args.sample)
        with stop_on_sigint(quiet=args.quiet) as stop:
            run = simulate_scenario(scenario, progress=not args.quiet, stop=stop)
        with output_directory(args.out) as tmp:
            summary = write_scenario_run(tmp, run.scenario, run.logs)
        print(json.dumps({"out": args.out, "sample": drawn, **summary}, indent=2))
        return EXIT_INTERRUPTED if run.logs.records["interrupted"] else 0
    if not (os.path.isdir(args.out) and os.listdir(args.out)):
        check_output_directory(args.out)  # --resume checks the study in it

    def echo(*a, **k):
        if not args.quiet:
            print(*a, **{"file": sys.stderr, **k})

    started = time.time()
    with stop_on_sigint("cancelling the runs in flight", args.quiet) as stop:
        counts = runner.execute(
            study,
            base,
            args.out,
            **cluster,
            resume=args.resume,
            limit=args.limit,
            progress=not args.quiet,
            echo=echo,
            stop=stop,
        )
    if counts["ok"] + counts["failed"]:
        runner.write_execution_log(
            args.out,
            {
                "started": started,
                "elapsed_s": time.time() - started,
                "workers": args.workers,
                "scheduler": args.scheduler,
                **counts,
            },
        )
    summary = write_study_report(args.out)
    print(
        json.dumps(
            {
                "out": args.out,
                "this_execution": counts,
                "runs": summary["runs"],
                "status": summary["status"],
                "success": summary["success"],
            },
            indent=2,
        )
    )
    return EXIT_INTERRUPTED if counts.get("interrupted") else 0
