"""A study's rows: one declared schema, written in few files.

Every column and its Arrow type is declared here, once: the drawn
parameters (`diagrams.study.config.sample_scenario`), the run's status and
every figure of the scenario summary (`diagrams.analysis.scenario`),
flattened (`flatten`: nested dicts as dotted names, lists as comma-joined
strings). Every column is nullable: a failed run has no summary, a run that
never reached its goal no time to goal. A row with a key not declared here
is refused (`check_row`), so a new summary figure fails the tests until it
is given its column: add it to `SUMMARY` below.

Finished runs are appended to ``DIR/rows/`` in flushes, each flush one
Parquet file (``part-NNNNN.parquet``, written to a hidden temporary name,
then renamed), and the study ends by writing all of them, ordered by
sample, as ``DIR/rows.parquet``. Both read as one table:
``pyarrow.dataset.dataset("DIR/rows")``, ``pandas.read_parquet("DIR/rows.parquet")``.
"""

import json
import os

import pyarrow as pa
import pyarrow.parquet as pq

from diagrams.analysis.scenario import RUN_END_AND_STRIKE_KEYS

ROWS = "rows"
ROWS_FILE = "rows.parquet"

_F, _I, _S, _B = pa.float64(), pa.int64(), pa.string(), pa.bool_()

#: The drawn parameters of a sample.
DRAWN = {
    "sample": _I,
    "start_x": _F,
    "start_y": _F,
    "start_theta": _F,
    "goal_x": _F,
    "goal_y": _F,
    "goal_theta": _F,
    "draws": _I,
    "obstacle_layout": _I,
    "fault_set": _S,
    "fault_kind": _S,
    "fault_time_s": _F,
    "fault_progress": _F,
    "effectiveness": _F,
    "diagnosis": _S,
    "camera": _B,
    "mu_static": _F,
    "mass_factor": _F,
    "axle_damping": _F,
}

#: What the run itself records: status (ok, failed, timeout, infeasible),
#: the error of a run that is not ok, and its wall time.
RUN = {
    "status": _S,
    "error": _S,
    "traceback": _S,
    "run_wall_time_s": _F,
}

#: The scenario summary, flattened.
SUMMARY = {
    "scenario": _S,
    "description": _S,
    "sim_time_s": _F,
    "wall_time_s": _F,
    "realtime_factor": _F,
    "reached_goal": _B,
    "time_to_goal_s": _F,
    "final_position_error_m": _F,
    "final_heading_error_rad": _F,
    "final_x_m": _F,
    "final_y_m": _F,
    "heading_controlled": _B,
    "min_clearance_m": _F,
    "collided": _B,
    "max_abs_torque_Nm": _F,
    "max_friction_ratio": _F,
    "slip_events": _I,
    "mode_switches": _I,
    "slip_time_fraction": _F,
    "max_wheel_speed_radps": _F,
    "motor_no_load_speed_radps": _F,
    "motor_limited_fraction": _F,
    "max_torque_above_available_Nm": _F,
    "time_to_goal_position_s": _F,
    "rest_time_s": _F,
    "settle_after_goal_s": _F,
    "faults.wheels": _S,
    "faults.kinds": _S,
    "faults.oracle_delay_s": _F,
    "allocation": _S,
    "navigation": _S,
    "navigation_k": _F,
    "safety_filter_active_fraction": _F,
    "min_barrier_m": _F,
    "diagnosis.source": _S,
    "diagnosis.isolated_wheels": _S,
    "diagnosis.isolation_time_s": _F,
    "diagnosis.final_isolation_time_s": _F,
    # With the bank (and its excitations) in the loop.
    "diagnosis.outcome": _S,
    "diagnosis.locked_confidence": _F,
    "diagnosis.excitation_count": _I,
    "diagnosis.excitation_time_s": _F,
    "diagnosis.excitations": _S,
    # With the camera in the loop.
    "pose_error_rms_m": _F,
    "pose_error_max_m": _F,
    "heading_error_rms_rad": _F,
    "heading_error_max_rad": _F,
    "marker_detection_rate": _F,
    "camera_frame_ms_median": _F,
    # How the run ended and when the faults struck, declared with the summary.
    **{
        name: {"str": _S, "float?": _F}[kind]
        for name, (kind, _) in RUN_END_AND_STRIKE_KEYS.items()
    },
}

#: The table of every study: the columns above, in that order, all nullable.
SCHEMA = pa.schema(
    [
        pa.field(name, kind, nullable=True)
        for part in (DRAWN, RUN, SUMMARY)
        for name, kind in part.items()
    ]
)


def flatten(prefix: str, value, out: dict):
    """Summary entries as flat columns: numbers, booleans, strings; lists as
    comma-joined strings (lists of records as JSON); dicts with dotted
    names."""
    if isinstance(value, dict):
        for k, v in value.items():
            flatten(f"{prefix}{k}.", v, out)
        return
    key = prefix[:-1]
    if isinstance(value, (list, tuple)) and any(isinstance(v, dict) for v in value):
        out[key] = json.dumps(value)  # records: one JSON string
    elif isinstance(value, (list, tuple)):
        out[key] = ",".join(str(v) for v in value)
    elif isinstance(value, bool) or value is None or isinstance(value, str):
        out[key] = value
    elif isinstance(value, int):
        out[key] = int(value)
    else:
        out[key] = float(value)


def check_row(row: dict) -> dict:
    """`row`, or ValueError naming its keys that have no column."""
    unknown = sorted(set(row) - set(SCHEMA.names))
    if unknown:
        raise ValueError(
            f"study row: {', '.join(unknown)} not in the study's columns: "
            "declare each in diagrams/study/rows.py (SUMMARY or DRAWN)"
        )
    return row


def to_table(rows) -> pa.Table:
    """`rows` (dicts) as a table of `SCHEMA` (missing keys null)."""
    return pa.Table.from_pylist([check_row(r) for r in rows], schema=SCHEMA)


def conform(table: pa.Table) -> pa.Table:
    """A table read from disk in `SCHEMA`: missing columns null, every
    column cast to its declared type (files of an older version included)."""
    check_row(dict.fromkeys(table.column_names))
    columns = [
        table.column(f.name).cast(f.type)
        if f.name in table.column_names
        else pa.nulls(table.num_rows, f.type)
        for f in SCHEMA
    ]
    return pa.Table.from_arrays(columns, schema=SCHEMA)


def _write_atomically(table: pa.Table, path: str):
    folder, name = os.path.split(path)
    tmp = os.path.join(folder, f".{name}.tmp")  # hidden: no reader sees it
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def _parts(out_dir) -> list[str]:
    rows = os.path.join(out_dir, ROWS)
    if not os.path.isdir(rows):
        return []
    return sorted(
        os.path.join(rows, f)
        for f in os.listdir(rows)
        if f.endswith(".parquet") and not f.startswith((".", "_"))
    )


def write_part(out_dir, rows: list[dict]) -> str | None:
    """Appends `rows` to `out_dir`/rows/ as one new file; returns its path."""
    if not rows:
        return None
    taken = [os.path.basename(p) for p in _parts(out_dir)]
    numbers = [
        int(f[5:10]) for f in taken if f.startswith("part-") and f[5:10].isdigit()
    ]
    path = os.path.join(
        out_dir, ROWS, f"part-{max(numbers, default=-1) + 1:05d}.parquet"
    )
    _write_atomically(to_table(rows), path)
    return path


def read_table(out_dir) -> pa.Table:
    """Every row on disk (rows.parquet and the flushes in rows/, those of an
    unfinished execution included), one per sample (the last written),
    ordered by sample."""
    paths = _parts(out_dir)
    consolidated = os.path.join(out_dir, ROWS_FILE)
    if os.path.exists(consolidated):
        paths.insert(0, consolidated)
    if not paths:
        return SCHEMA.empty_table()
    table = pa.concat_tables([conform(pq.read_table(p)) for p in paths])
    latest = {s: k for k, s in enumerate(table.column("sample").to_pylist())}
    order = [latest[s] for s in sorted(latest)]
    return table.take(order)


def consolidate(out_dir) -> pa.Table:
    """Writes every row on disk as `out_dir`/rows.parquet; returns them."""
    table = read_table(out_dir)
    _write_atomically(table, os.path.join(out_dir, ROWS_FILE))
    return table
