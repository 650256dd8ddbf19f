"""Running a study on Dask distributed, one Parquet row per run.

The runs go to an embedded `LocalCluster` (one single-threaded process
worker per core, listening on 127.0.0.1 only) or, with `scheduler=ADDRESS`,
to an existing cluster (`dask scheduler`, `dask worker`), unchanged
(`diagrams.parallel`); with `workers=1` and no scheduler they run in this
process, one after the other. The cluster is reached before anything is
written. Finished runs are flushed to ``rows/`` every `FLUSH_ROWS` rows or
`FLUSH_S` seconds (one file a flush, `diagrams.study.rows`), so a crash, a
lost worker or Ctrl-C costs at most the runs in flight and those of the
last seconds; each execution ends by writing ``rows.parquet``, every row of
the study, and `resume` skips the samples on disk in either.

A failing run, whatever the failure (Drake's aborts reach Python as
SystemExit), is its row, status ``failed`` with the error: the worker lives
on and the sample is not retried. A worker that dies (out of memory, a
signal) is replaced, and Dask runs its samples again elsewhere.
"""

import contextlib
import json
import math
import os
import time
import traceback

from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from diagrams.parallel import dask_client, failure_message, finished_futures
from diagrams.study import rows
from diagrams.study.config import StudyConfig, sample_scenario
from diagrams.study.rows import ROWS, ROWS_FILE

STUDY_FILE = "study.yaml"
BASE_FILE = "base_scenario.yaml"
#: A flush of finished rows to rows/ at least every FLUSH_ROWS rows and
#: every FLUSH_S seconds (checked as runs finish), and at the end.
FLUSH_ROWS = 200
FLUSH_S = 30.0


def completed_samples(out_dir) -> set[int]:
    """The samples with a row on disk (rows.parquet and rows/)."""
    return set(rows.read_table(out_dir).column("sample").to_pylist())


def run_sample(study: StudyConfig, base, index: int, stop=None) -> dict:
    """One run (executed on a worker): its drawn parameters, status ("ok",
    "failed" with the error, "timeout", "infeasible"), wall time and every
    summary figure (`diagrams.study.rows`). Never raises for a failing
    run, whatever the failure (a SystemExit too), but KeyboardInterrupt.
    `base` is the base ScenarioConfig or its YAML text (what is sent to
    workers: Drake's SimulatorConfig inside it does not pickle). `stop()` turning true ends
    the simulation early, as the timeout does (the row is then no result)."""
    from diagrams.scenario import ScenarioConfig
    from diagrams.study.config import InfeasibleSample

    start = time.perf_counter()
    row = {"sample": int(index)}
    try:
        if isinstance(base, str):
            base = yaml_load_typed(schema=ScenarioConfig, data=base).validate()
        scenario, drawn = sample_scenario(study, base, index)
        row.update(drawn)
        summary = simulate_summary(scenario, study.timeout_s, stop)
        flat = {}
        rows.flatten("", summary, flat)
        row.update(rows.check_row(flat))
        row["status"] = "ok"
        row["error"] = None
    except InfeasibleSample as e:
        row.update(e.drawn, status="infeasible", error=str(e))
    except TimeoutError as e:
        row.update(status="timeout", ended="timeout", error=str(e))
    except KeyboardInterrupt:
        raise  # Ctrl-C of a run in this process: the command's to handle
    except BaseException as e:
        # Any failure of the run, Drake's aborts (SystemExit) included, is
        # this sample's row: the worker lives on and Dask does not retry a
        # deterministic failure elsewhere.
        row.update(
            status="failed",
            error=failure_message(e),
            traceback=traceback.format_exc(limit=5),
        )
    row["run_wall_time_s"] = time.perf_counter() - start
    return row


def simulate_summary(scenario, timeout_s: float, stop=None) -> dict:
    """Simulates `scenario` (at most `timeout_s` of wall time, and until
    `stop()` turns true) and returns its summary.json contents."""
    from diagrams.analysis.scenario import summarize_scenario
    from diagrams.closed_loop import simulate_scenario

    start = time.perf_counter()

    def out_of_time() -> bool:
        return time.perf_counter() - start > timeout_s or (stop is not None and stop())

    run = simulate_scenario(scenario, stop=out_of_time)
    if run.logs.records["interrupted"]:
        raise TimeoutError(
            f"stopped at t = {run.time[-1]:.3f} s by the wall-time limit of "
            f"{timeout_s} s"
        )
    return summarize_scenario(scenario, run.logs)


class RowWriter:
    """Finished rows, appended to rows/ in flushes (`rows.write_part`): every
    `flush_rows` rows or `flush_s` seconds, and on `flush()`."""

    def __init__(self, out_dir, flush_rows=FLUSH_ROWS, flush_s=FLUSH_S):
        self.out_dir, self.flush_rows, self.flush_s = out_dir, flush_rows, flush_s
        self.pending: list[dict] = []
        self.last = time.monotonic()

    def add(self, row: dict):
        self.pending.append(rows.check_row(row))
        if (
            len(self.pending) >= self.flush_rows
            or time.monotonic() - self.last >= self.flush_s
        ):
            self.flush()

    def flush(self):
        rows.write_part(self.out_dir, self.pending)
        self.pending = []
        self.last = time.monotonic()


def read_rows(out_dir) -> list[dict]:
    """The study's rows.parquet (written at each execution's end; a crashed
    one's by `rows.consolidate`): every row, ordered by sample, each with
    every column."""
    import pyarrow.parquet as pq

    return rows.conform(pq.read_table(os.path.join(out_dir, ROWS_FILE))).to_pylist()


def prepare_output(out_dir, study: StudyConfig, base, resume: bool):
    """Creates `out_dir` for a new study, or checks that it holds this study
    when resuming. Never removes anything."""
    study_text = yaml_dump_typed(study)
    existing = os.path.join(out_dir, STUDY_FILE)
    if os.path.exists(out_dir) and os.listdir(out_dir):
        if not os.path.exists(existing):
            raise ValueError(
                f"--out {out_dir}: the folder exists and is not a "
                "study's: choose an empty or new folder"
            )
        if not resume:
            raise ValueError(
                f"--out {out_dir}: the folder holds a study "
                f"({len(completed_samples(out_dir))} runs): pass "
                "--resume to continue it, or choose another --out"
            )
        with open(existing) as f:
            if f.read() != study_text:
                raise ValueError(
                    f"--out {out_dir}: the study there differs "
                    "from this study file: --resume continues "
                    "only the same study"
                )
    os.makedirs(os.path.join(out_dir, ROWS), exist_ok=True)
    for name, text in ((STUDY_FILE, study_text), (BASE_FILE, yaml_dump_typed(base))):
        path = os.path.join(out_dir, name)
        if not os.path.exists(path):
            with open(path + ".tmp", "w") as f:
                f.write(text)
            os.replace(path + ".tmp", path)


@contextlib.contextmanager
def study_client(workers=None, scheduler=None, security=None, echo=print):
    """The Dask client of a study (`diagrams.parallel.dask_client`), or None
    for runs in this process (`workers` 1, no `scheduler`)."""
    if scheduler is None and workers == 1:
        yield None
        return
    with dask_client(workers, scheduler, security, echo) as client:
        link = getattr(client, "dashboard_link", None)
        if link:
            echo(f"Dask dashboard: {link}")
        yield client


def execute(
    study: StudyConfig,
    base,
    out_dir,
    *,
    workers=None,
    scheduler=None,
    security=None,
    resume=False,
    limit=None,
    progress=True,
    echo=print,
    stop=None,
    flush_rows=FLUSH_ROWS,
    flush_s=FLUSH_S,
) -> dict:
    """Runs the study's missing samples (the first `limit` of them when
    given) and returns counts of this execution. The cluster is reached
    before `out_dir` is created (a cluster that cannot be reached leaves
    nothing). Finished rows go to rows/ in flushes (`RowWriter`), and the
    execution ends by writing rows.parquet, every row of the study. When
    `stop()` (read twice a second) turns true, the runs in flight are
    cancelled and counts has ``interrupted``; every finished row stays on
    disk."""
    with study_client(workers, scheduler, security, echo) as client:
        return _execute(
            study,
            base,
            out_dir,
            client,
            resume,
            limit,
            progress,
            echo,
            stop,
            RowWriter(out_dir, flush_rows, flush_s),
        )


def _execute(study, base, out_dir, client, resume, limit, progress, echo, stop, writer):
    from tqdm import tqdm

    prepare_output(out_dir, study, base, resume)
    total = study.samples if limit is None else min(study.samples, int(limit))
    done = completed_samples(out_dir)
    todo = [i for i in range(total) if i not in done]
    counts = {"skipped": total - len(todo), "ok": 0, "failed": 0}
    if not todo:
        rows.consolidate(out_dir)
        echo(f"{out_dir}: all {total} samples done; nothing to run")
        return counts
    bar = tqdm(total=len(todo), desc=study.name, unit="run", disable=not progress)

    def record(row):
        writer.add(row)
        counts["ok" if row["status"] == "ok" else "failed"] += 1
        bar.update(1)
        bar.set_postfix(done=counts["ok"], failed=counts["failed"])

    base_text = yaml_dump_typed(base)  # what every run reads, here or remote
    try:
        with bar:
            if client is None:
                for i in todo:
                    if stop is not None and stop():
                        break
                    row = run_sample(study, base_text, i, stop)
                    if stop is not None and stop():
                        break  # cut short: not a result (--resume runs it again)
                    record(row)
            else:
                futures = [
                    client.submit(
                        run_sample, study, base_text, i, key=f"sample-{i}", pure=False
                    )
                    for i in todo
                ]
                for future in finished_futures(client, futures, stop):
                    record(_result_row(future))
    finally:
        writer.flush()  # what finished stays, whatever ends the execution
    rows.consolidate(out_dir)
    if counts["ok"] + counts["failed"] < len(todo):
        counts["interrupted"] = True
    return counts


def _result_row(future) -> dict:
    """The row a finished run returned, or a failed row when Dask lost it
    beyond its retries (a worker that died with it more than allowed)."""
    try:
        return future.result()
    except Exception as e:
        return {
            "sample": int(future.key.split("-")[1]),
            "status": "failed",
            "error": failure_message(e),
        }


def write_execution_log(out_dir, entry: dict):
    """Appends one line per execution (start, end, workers, counts) to
    executions.jsonl: the study's wall time, which no row holds."""
    with open(os.path.join(out_dir, "executions.jsonl"), "a") as f:
        f.write(json.dumps(entry) + "\n")


def total_elapsed_s(out_dir) -> float:
    path = os.path.join(out_dir, "executions.jsonl")
    if not os.path.exists(path):
        return math.nan
    with open(path) as f:
        return sum(json.loads(line)["elapsed_s"] for line in f if line.strip())
