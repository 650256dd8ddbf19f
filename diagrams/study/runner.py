"""Running a study on Dask distributed, one Parquet row per run.

The runs go to an embedded `LocalCluster` (one single-threaded process
worker per core, listening on 127.0.0.1 only) or, with `scheduler=ADDRESS`,
to an existing cluster (`dask scheduler`, `dask worker`), unchanged
(`diagrams.parallel`); with `workers=1` and no scheduler they run in this
process, one after the other. Each
finished run is written at once as `rows/sample-NNNNN.parquet` (written to
a temporary name, then renamed), so a crash, a lost worker or Ctrl-C costs
at most the runs in flight, and `resume` skips the samples on disk.
"""

import json
import math
import os
import time
import traceback

import pyarrow as pa
import pyarrow.parquet as pq
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from diagrams.parallel import dask_client, finished_futures
from diagrams.study.config import StudyConfig, sample_scenario

ROWS = "rows"
STUDY_FILE = "study.yaml"
BASE_FILE = "base_scenario.yaml"


def row_path(out_dir, index: int) -> str:
    return os.path.join(out_dir, ROWS, f"sample-{index:05d}.parquet")


def completed_samples(out_dir) -> set[int]:
    rows = os.path.join(out_dir, ROWS)
    if not os.path.isdir(rows):
        return set()
    return {
        int(f[7:12])
        for f in os.listdir(rows)
        if f.startswith("sample-") and f.endswith(".parquet")
    }


def _flatten(prefix: str, value, out: dict):
    """Summary entries as flat columns: numbers, booleans, strings; lists as
    comma-joined strings; dicts with dotted names."""
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}{k}.", v, out)
        return
    key = prefix[:-1]
    if isinstance(value, (list, tuple)):
        out[key] = ",".join(str(v) for v in value)
    elif isinstance(value, bool) or value is None or isinstance(value, str):
        out[key] = value
    elif isinstance(value, int):
        out[key] = int(value)
    else:
        out[key] = float(value)


def run_sample(study: StudyConfig, base, index: int, stop=None) -> dict:
    """One run (executed on a worker): its drawn parameters, status ("ok",
    "failed" with the error, "timeout", "infeasible"), wall time and every
    summary figure. Never raises for a failing run. `base` is the base
    ScenarioConfig or its YAML text (what is sent to workers: Drake's
    SimulatorConfig inside it does not pickle). `stop()` turning true ends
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
        _flatten("", summary, row)
        row["status"] = "ok"
        row["error"] = None
    except InfeasibleSample as e:
        row.update(status="infeasible", error=str(e))
    except TimeoutError as e:
        row.update(status="timeout", error=str(e))
    except Exception as e:  # a failing sample is recorded, not fatal
        row.update(
            status="failed",
            error=f"{type(e).__name__}: {e}",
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


def write_row(out_dir, row: dict):
    path = row_path(out_dir, row["sample"])
    tmp = path + ".tmp"
    pq.write_table(pa.Table.from_pylist([row]), tmp)
    os.replace(tmp, path)


def read_rows(out_dir) -> list[dict]:
    """Every completed row, ordered by sample."""
    rows = os.path.join(out_dir, ROWS)
    files = sorted(f for f in os.listdir(rows) if f.endswith(".parquet"))
    if not files:
        return []
    tables = [pq.read_table(os.path.join(rows, f)) for f in files]
    table = pa.concat_tables(tables, promote_options="permissive")
    return table.to_pylist()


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
) -> dict:
    """Runs the study's missing samples (the first `limit` of them when
    given) and returns counts of this execution. When `stop()` (read twice a
    second) turns true, the runs in flight are cancelled and counts has
    ``interrupted``; every finished row stays on disk."""
    from tqdm import tqdm

    prepare_output(out_dir, study, base, resume)
    total = study.samples if limit is None else min(study.samples, int(limit))
    done = completed_samples(out_dir)
    todo = [i for i in range(total) if i not in done]
    counts = {"skipped": total - len(todo), "ok": 0, "failed": 0}
    if not todo:
        echo(f"{out_dir}: all {total} samples done; nothing to run")
        return counts
    bar = tqdm(total=len(todo), desc=study.name, unit="run", disable=not progress)

    def record(row):
        write_row(out_dir, row)
        counts["ok" if row["status"] == "ok" else "failed"] += 1
        bar.update(1)
        bar.set_postfix(done=counts["ok"], failed=counts["failed"])

    base_text = yaml_dump_typed(base)  # what every run reads, here or remote
    with bar:
        if scheduler is None and workers == 1:
            for i in todo:
                if stop is not None and stop():
                    break
                row = run_sample(study, base_text, i, stop)
                if stop is not None and stop():
                    break  # cut short: not a result (--resume runs it again)
                record(row)
        else:
            with dask_client(workers, scheduler, security, echo) as client:
                link = getattr(client, "dashboard_link", None)
                if link:
                    echo(f"Dask dashboard: {link}")
                futures = [
                    client.submit(
                        run_sample, study, base_text, i, key=f"sample-{i}", pure=False
                    )
                    for i in todo
                ]
                for future in finished_futures(client, futures, stop):
                    record(_result_row(future))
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
            "error": f"{type(e).__name__}: {e}",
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
