"""Monte Carlo studies: sampling, Dask execution, resume, lost workers, an
external scheduler, and the report's statistics."""

import contextlib
import copy
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time

import cloudpickle
import numpy as np
import pyarrow.parquet as pq
import pytest
from pydrake.common.yaml import yaml_dump_typed

from diagrams.study import report as study_report
from diagrams.study import runner
from diagrams.study.config import (
    InfeasibleSample,
    Real,
    StudyConfig,
    layout_scenario,
    load_study,
    sample_scenario,
    study_layouts,
)
from diagrams.study.report import (
    OUTCOMES,
    Z95,
    diagnosis_correct,
    outcome,
    succeeded,
    summarize_study,
    wilson_interval,
)
from systems.control.navigation_controller import ControllerConfig

#: Columns that hold wall-clock time: the only ones two runs may differ in.
WALL_TIME = ("run_wall_time_s", "wall_time_s", "realtime_factor")


def _cli(*args, timeout=600, **kwargs):
    return subprocess.run(
        [sys.executable, "-m", "diagrams", *args],
        timeout=timeout,
        capture_output=True,
        text=True,
        **kwargs,
    )


def _comparable(rows):
    return [{k: v for k, v in r.items() if k not in WALL_TIME} for r in rows]


@pytest.mark.parametrize("k, n", [(0, 20), (8, 20), (20, 20), (3, 1000), (500, 1000)])
def test_wilson_interval_solves_its_defining_quadratic(k, n):
    """The Wilson bounds are the p with |p_hat - p| = z sqrt(p (1 - p) / n)."""
    lo, hi = wilson_interval(k, n)
    p_hat = k / n
    for p in (lo, hi):
        assert (p_hat - p) ** 2 == pytest.approx(Z95**2 * p * (1 - p) / n, abs=1e-12)
    assert lo <= p_hat <= hi
    # Symmetric under exchanging successes and failures.
    lo2, hi2 = wilson_interval(n - k, n)
    assert lo2 == pytest.approx(1 - hi) and hi2 == pytest.approx(1 - lo)


@pytest.mark.parametrize("n", [10, 13, 86, 1000])
def test_wilson_interval_holds_an_all_or_nothing_rate(n):
    # n of n: the bound is 1 exactly (in floating point it came out a hair
    # below for these n, and the success figure's error bar went negative).
    assert wilson_interval(n, n)[1] == 1.0
    assert wilson_interval(0, n)[0] == 0.0


def test_real_distributions():
    rng = np.random.default_rng(1)
    u = [Real(uniform=[2.0, 3.0]).draw(rng) for _ in range(2000)]
    assert (
        2.0 <= min(u) and max(u) <= 3.0 and np.mean(u) == pytest.approx(2.5, abs=0.03)
    )
    g = [Real(normal=[1.0, 0.5]).draw(rng) for _ in range(4000)]
    assert np.mean(g) == pytest.approx(1.0, abs=0.03)
    assert np.std(g) == pytest.approx(0.5, abs=0.03)
    assert {Real(choice=[1.0, 4.0]).draw(rng) for _ in range(50)} == {1.0, 4.0}
    with pytest.raises(ValueError, match="x: give exactly one"):
        Real(fixed=1.0, uniform=[0.0, 1.0]).validate("x")
    with pytest.raises(ValueError, match=r"y.uniform must be \[low, high\]"):
        Real(uniform=[1.0, 0.0]).validate("y")


def test_samples_depend_only_on_seed_and_index():
    study, base = load_study("quick")
    a, drawn_a = sample_scenario(study, base, 5)
    for i in (0, 9, 3):
        sample_scenario(study, base, i)
    b, drawn_b = sample_scenario(study, base, 5)
    assert drawn_a == drawn_b and yaml_dump_typed(a) == yaml_dump_typed(b)
    other = copy.deepcopy(study)
    other.seed += 1
    assert sample_scenario(other, base, 5)[1] != drawn_a
    # Every drawn start is feasible and far enough from the goal.
    for i in range(study.samples):
        sc, drawn = sample_scenario(study, base, i)
        assert math.hypot(sc.goal[0] - sc.start[0], sc.goal[1] - sc.start[1]) >= (
            study.min_start_goal_distance_m
        )
        assert math.hypot(*sc.start[:2]) < sc.workspace.radius - sc.robot.robot_radius_m
        assert (len(sc.faults.wheels) == 2) == (not sc.control_heading)


def test_drawn_fault_kinds_reach_the_scenario_and_its_controller():
    study, base = load_study("quick")
    study.faults.sets = [[2], [1, 4]]
    study.faults.kinds = ["partial", "locked"]
    study.faults.effectiveness = Real(uniform=[0.3, 0.7])
    study.validate()
    seen = set()
    for i in range(30):
        sc, drawn = sample_scenario(study, base, i)
        sc.validate()  # a drawn sample is a valid scenario
        faults = sc.faults.wheel_faults()
        assert [f.wheel for f in faults] == sc.faults.wheels
        assert {f.kind for f in faults} == {drawn["fault_kind"]}
        seen.add((len(faults), drawn["fault_kind"]))
        if drawn["fault_kind"] == "partial":
            assert all(f.effectiveness == drawn["effectiveness"] for f in faults)
            assert 0.3 <= drawn["effectiveness"] <= 0.7
            # Weaker wheels still act: every degree of freedom is left.
            assert sc.control_heading
        else:
            # A lock takes two degrees of freedom: one wheel only, position.
            assert len(faults) == 1 and not sc.control_heading
    assert seen == {(1, "partial"), (1, "locked"), (2, "partial")}
    # The run injects them: the oracle tells the controller.
    row = runner.run_sample(study, base, 0)
    assert row["status"] == "ok", row.get("error")
    study.faults.kinds = ["locked"]
    with pytest.raises(ValueError, match="only 'locked' with a two-wheel set"):
        study.validate()
    study.faults.kinds = ["partial"]
    study.faults.effectiveness = Real(normal=[0.5, 0.1])
    with pytest.raises(ValueError, match=r"effectiveness must draw within \(0, 1\)"):
        study.validate()


def test_infeasible_sample_is_reported_after_max_tries():
    study, base = load_study("quick")
    study.start.x = Real(fixed=10.0)  # outside the 2.5 m wall
    study.max_tries = 7
    with pytest.raises(InfeasibleSample, match="in 7 draws"):
        sample_scenario(study, base, 0)
    row = runner.run_sample(study, base, 0)
    assert row["status"] == "infeasible"
    # Its other drawn parameters are in the row (the report groups by
    # them), and no start or goal.
    assert row["obstacle_layout"] == -1 and row["fault_set"] in (
        "none",
        *("+".join(map(str, s)) for s in study.faults.sets),
    )
    assert row["draws"] == 7 and "start_x" not in row


def test_study_validation_names_the_field():
    with pytest.raises(ValueError, match="samples.*integer >= 1"):
        StudyConfig(samples=0).validate()
    with pytest.raises(ValueError, match="diagnosis: 'tables?' is not one of"):
        StudyConfig(diagnosis=["table"]).validate()
    study = StudyConfig()
    study.faults.sets = [[1, 5]]
    with pytest.raises(ValueError, match="faults.sets"):
        study.validate()


def test_summary_counts_and_groups():
    rows = [
        {
            "sample": 0,
            "status": "ok",
            "reached_goal": True,
            "collided": False,
            "fault_set": "none",
            "fault_kind": "none",
            "diagnosis": "oracle",
        },
        {
            "sample": 1,
            "status": "ok",
            "reached_goal": False,
            "collided": False,
            "fault_set": "1",
            "fault_kind": "loss",
            "diagnosis": "oracle",
        },
        {
            "sample": 2,
            "status": "failed",
            "error": "x",
            "fault_set": "1",
            "fault_kind": "loss",
            "diagnosis": "oracle",
        },
    ]
    s = summarize_study(rows)
    assert s["runs"] == 3 and s["status"] == {"failed": 1, "ok": 2}
    assert s["success"]["successes"] == 1
    assert s["success_by"]["fault_set"]["1"]["n"] == 2
    assert s["success_by"]["fault_set"]["1"]["successes"] == 0


#: One hand-made row of each outcome (and the ways to reach some).
OUTCOME_ROWS = [
    ("arrived", {"status": "ok", "reached_goal": True, "collided": False}),
    (
        "stalled",  # at rest short of the goal
        {"status": "ok", "reached_goal": False, "collided": False, "ended": "stalled"},
    ),
    (
        "stalled",  # its duration over, not at the goal
        {"status": "ok", "reached_goal": False, "collided": False, "ended": "duration"},
    ),
    ("collided", {"status": "ok", "reached_goal": False, "collided": True}),
    ("collided", {"status": "ok", "reached_goal": True, "collided": True}),
    ("failed", {"status": "failed", "error": "SystemExit: Drake abort"}),
    ("timed_out", {"status": "timeout", "ended": "timeout", "error": "stopped"}),
    ("infeasible", {"status": "infeasible", "error": "no feasible pair"}),
]


@pytest.mark.parametrize("expected, row", OUTCOME_ROWS)
def test_each_row_has_one_outcome(expected, row):
    assert outcome(row) == expected
    assert succeeded(row) == (expected == "arrived")


def test_the_outcomes_cover_every_status_and_refuse_others():
    assert {e for e, _ in OUTCOME_ROWS} == set(OUTCOMES)
    with pytest.raises(ValueError, match="study row 3: status 'done' is not one of"):
        outcome({"sample": 3, "status": "done"})


def test_outcome_counts_by_layout_and_fault_set_match_the_rows():
    rng = np.random.default_rng(5)
    rows = []
    for i in range(200):
        _, row = OUTCOME_ROWS[int(rng.integers(len(OUTCOME_ROWS)))]
        rows.append(
            {
                **row,
                "sample": i,
                "obstacle_layout": int(rng.integers(-1, 4)),
                "fault_set": str(rng.choice(["none", "1", "2+3"])),
                "final_position_error_m": float(rng.uniform(0.1, 3.0)),
            }
        )
    rows[0].pop("obstacle_layout")  # a row without one (an older infeasible)
    s = summarize_study(rows)
    assert s["outcomes"] == {o: sum(outcome(r) == o for r in rows) for o in OUTCOMES}
    names = {-1: "base", None: "unknown", **{k: str(k) for k in range(4)}}
    for key, name in (("obstacle_layout", names.get), ("fault_set", str)):
        by = s["outcomes_by"][key]
        groups = {name(r.get(key)) for r in rows}
        assert set(by) == groups
        for g in groups:
            mine = [r for r in rows if name(r.get(key)) == g]
            assert by[g] == {o: sum(outcome(r) == o for r in mine) for o in OUTCOMES}
    distances = [r["final_position_error_m"] for r in rows if outcome(r) == "stalled"]
    q = s["stalled_final_distance_m"]
    assert q["n"] == len(distances) and q["max"] == max(distances)
    assert q["p50"] == pytest.approx(float(np.median(distances)))
    assert q["p5"] <= q["p25"] <= q["p50"] <= q["p75"] <= q["p95"] <= q["max"]


def test_the_arrival_study_is_fault_free_from_anywhere_in_admissible_layouts():
    study, base = load_study("arrival")
    assert study.samples >= 500 and study.duration_s == 60.0
    assert study.stop_at_rest_s == 2.0 and study.diagnosis == ["oracle"]
    assert study.faults.sets == [[]]
    layouts = study_layouts(study, base)
    assert len(layouts) >= 5 and all(2 <= len(o) <= 5 for o in layouts.values())
    for k, obstacles in layouts.items():
        # The scenario's validation (obstacles apart and inside the wall,
        # passages wider than the robot), and no overlap of the inflated
        # discs, computed here.
        layout_scenario(base, obstacles)
        rr = base.robot.robot_radius_m
        for i, a in enumerate(obstacles):
            ca = np.asarray(a.center)
            assert np.hypot(*ca) + a.radius + rr < base.workspace.radius - rr, k
            for b in obstacles[i + 1 :]:
                gap = np.hypot(*(ca - b.center)) - a.radius - b.radius
                assert gap > 2 * rr, k
    # Every drawn sample is a valid, fault-free scenario in one of them.
    seen = set()
    for i in range(60):
        sc, drawn = sample_scenario(study, base, i)
        sc.validate()
        seen.add(drawn["obstacle_layout"])
        assert not sc.faults.wheels and drawn["fault_set"] == "none"
        assert sc.workspace.obstacles == layouts[drawn["obstacle_layout"]]
    assert seen == set(layouts)


def test_an_inadmissible_obstacle_layout_is_refused_on_loading(tmp_path):
    path = tmp_path / "tight.yaml"
    path.write_text(
        "name: tight\nbase: scenario1\nobstacle_layouts:\n"
        "  - [{center: [-0.6, 1.2], radius: 0.1}]\n"
        "  - [{center: [0.0, 0.0], radius: 0.3}, {center: [0.9, 0.0], radius: 0.2}]\n"
    )
    with pytest.raises(
        ValueError,
        match=r"tight.yaml: obstacle_layouts\[1\] is not admissible: "
        "obstacles 1 and 2 are 0.4 m apart",
    ):
        load_study(path)


def test_a_fault_after_arrival_is_not_scored_as_a_diagnosis():
    # At rest on the goal the wheels carry no torque: a fault that strikes
    # then cannot show in the poses, so it is counted, not scored.
    def row(sample, fault_time_s, isolated):
        return {
            "sample": sample,
            "status": "ok",
            "reached_goal": True,
            "collided": False,
            "fault_set": "2+3",
            "fault_kind": "loss",
            "diagnosis": "bank",
            "fault_time_s": fault_time_s,
            "time_to_goal_s": 12.0,
            "diagnosis.isolated_wheels": isolated,
            "diagnosis.isolation_time_s": 6.5 if isolated else None,
        }

    rows = [row(0, 5.0, "2,3"), row(1, 5.0, ""), row(2, 15.0, "")]
    assert [diagnosis_correct(r) for r in rows] == [True, False, None]
    d = summarize_study(rows)["diagnosis"]
    assert d["runs"] == 2 and d["accuracy"]["successes"] == 1
    assert d["faults_after_arrival"] == 1
    assert d["isolation_delay_s"]["max"] == 1.5


def test_quick_study_on_two_workers_then_resume(tmp_path):
    out = tmp_path / "quick"
    done = _cli("study", "quick", "--out", str(out), "--workers", "2", "--quiet")
    assert done.returncode == 0, done.stderr
    rows = runner.read_rows(out)
    assert [r["sample"] for r in rows] == list(range(20))
    assert all(r["status"] == "ok" for r in rows), [r.get("error") for r in rows]
    assert (out / "study_summary.json").is_file()
    before = {
        f: os.stat(out / "rows" / f).st_mtime_ns for f in os.listdir(out / "rows")
    }
    again = _cli("study", "quick", "--out", str(out), "--workers", "2", "--resume")
    assert again.returncode == 0, again.stderr
    assert "nothing to run" in again.stderr
    after = {f: os.stat(out / "rows" / f).st_mtime_ns for f in os.listdir(out / "rows")}
    assert after == before
    # Without --resume the folder is refused, not overwritten.
    refused = _cli("study", "quick", "--out", str(out), "--quiet")
    assert refused.returncode == 2 and "--resume" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1


@contextlib.contextmanager
def _cluster(workers=2):
    """A LocalCluster of the test's own (127.0.0.1) and its client: the
    test reads the workers' identities and pids through it."""
    from distributed import Client, LocalCluster

    with (
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=50,
        ) as cluster,
        Client(cluster) as client,
    ):
        cloudpickle.register_pickle_by_value(sys.modules[__name__])
        try:
            yield cluster, client
        finally:
            cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def _workers(client) -> dict:
    """{nanny address: (worker address, pid)} of the live workers."""
    info = client.scheduler_info(n_workers=-1)["workers"]
    pids = client.run(os.getpid)
    return {w["nanny"]: (address, pids[address]) for address, w in info.items()}


def _patch_simulation(action):
    """Replaces diagrams.closed_loop.simulate_scenario, in this process or
    on a worker (client.run), by one that calls `action(scenario, real,
    kwargs)`."""
    import diagrams.closed_loop

    real = getattr(diagrams.closed_loop, "_real_simulate_scenario", None)
    if real is None:
        real = diagrams.closed_loop._real_simulate_scenario = (
            diagrams.closed_loop.simulate_scenario
        )

    def simulate_scenario(scenario, **kwargs):
        return action(scenario, real, kwargs)

    diagrams.closed_loop.simulate_scenario = simulate_scenario


def _abort_sample(names):
    """An action for `_patch_simulation`: the samples named abort as Drake
    does, with SystemExit; the others run."""

    def action(scenario, real, kwargs):
        if scenario.name in names:
            raise SystemExit("Drake abort (injected by the test)")
        return real(scenario, **kwargs)

    return action


def _kill_once(marker):
    """An action: the first run that creates `marker` kills its worker
    (SIGKILL, as the out-of-memory killer does); every other run runs."""

    def action(scenario, real, kwargs):
        try:
            os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            return real(scenario, **kwargs)
        os.kill(os.getpid(), signal.SIGKILL)

    return action


def _quiet(*args, **kwargs):
    pass


def test_a_failing_run_fails_once_and_its_worker_lives_on(tmp_path):
    study, base = load_study("quick")
    out = tmp_path / "failing"
    with _cluster() as (cluster, client):
        client.run(_patch_simulation, _abort_sample({"quick-00003"}))
        before = _workers(client)
        counts = runner.execute(
            study,
            base,
            out,
            scheduler=cluster.scheduler_address,
            limit=6,
            progress=False,
            echo=_quiet,
        )
        after = _workers(client)
    # The same two worker processes: none died, none was restarted.
    assert len(before) == 2 and after == before
    assert counts == {"skipped": 0, "ok": 5, "failed": 1}
    rows = runner.read_rows(out)
    assert [r["sample"] for r in rows] == list(range(6))
    failed = [r for r in rows if r["status"] != "ok"]
    assert [r["sample"] for r in failed] == [3]
    assert failed[0]["status"] == "failed"
    assert failed[0]["error"] == "SystemExit: Drake abort (injected by the test)"
    assert "SystemExit" in failed[0]["traceback"]
    assert failed[0]["start_x"] is not None  # the drawn sample is kept


def test_a_killed_worker_is_replaced_and_its_run_retried(tmp_path):
    study, base = load_study("quick")
    out = tmp_path / "killed"
    with _cluster() as (cluster, client):
        client.run(_patch_simulation, _kill_once(str(tmp_path / "killed-one")))
        before = _workers(client)
        counts = runner.execute(
            study,
            base,
            out,
            scheduler=cluster.scheduler_address,
            limit=8,
            progress=False,
            echo=_quiet,
            flush_rows=1,
        )
        client.wait_for_workers(2)
        after = _workers(client)
    assert (tmp_path / "killed-one").exists()  # a worker was killed
    # Its nanny started a new worker process; the other lived on.
    assert set(after) == set(before)
    assert sum(after[n] != before[n] for n in before) == 1
    assert counts == {"skipped": 0, "ok": 8, "failed": 0}
    rows = runner.read_rows(out)
    assert [r["sample"] for r in rows] == list(range(8))
    assert {r["status"] for r in rows} == {"ok"}
    # Each finished run was flushed once: no file was written again.
    parts = sorted((out / "rows").glob("part-*.parquet"))
    samples = [s for p in parts for s in pq.read_table(p)["sample"].to_pylist()]
    assert sorted(samples) == list(range(8))


def _scheduler_address(scheduler_file, process):
    """The address the scheduler wrote to its file (it picked a free port
    itself: no port taken by another process between a probe and the
    start)."""
    while not scheduler_file.exists():
        assert process.poll() is None, "the scheduler exited"
        time.sleep(0.1)
    while True:
        try:
            return json.loads(scheduler_file.read_text())["address"]
        except (json.JSONDecodeError, KeyError):  # being written
            time.sleep(0.1)


def test_external_scheduler_gives_the_same_rows(tmp_path):
    scheduler_file = tmp_path / "scheduler.json"
    scheduler = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "distributed.cli.dask_scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--scheduler-file",
            str(scheduler_file),
            "--no-dashboard",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    workers = []
    try:
        address = _scheduler_address(scheduler_file, scheduler)
        workers = [
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "distributed.cli.dask_worker",
                    address,
                    "--nthreads",
                    "1",
                    "--host",
                    "127.0.0.1",
                    "--no-dashboard",
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            for _ in range(2)
        ]
        remote = _cli(
            "study",
            "quick",
            "--out",
            str(tmp_path / "remote"),
            "--limit",
            "6",
            "--scheduler",
            address,
            "--quiet",
        )
        assert remote.returncode == 0, remote.stderr
    finally:
        for p in workers + [scheduler]:
            p.terminate()
        for p in workers + [scheduler]:
            p.wait(timeout=60)
    local = _cli(
        "study",
        "quick",
        "--out",
        str(tmp_path / "local"),
        "--limit",
        "6",
        "--workers",
        "1",
        "--quiet",
    )
    assert local.returncode == 0, local.stderr
    a = _comparable(runner.read_rows(tmp_path / "remote"))
    b = _comparable(runner.read_rows(tmp_path / "local"))
    assert len(a) == 6 and a == b


def test_model_error_reaches_the_plant_only():
    """A drawn payload changes the simulated robot; the controller and the
    diagnosis keep the nominal model."""
    from diagrams.closed_loop import make_closed_loop

    study, base = load_study("quick")
    study.robot.mass_factor = Real(fixed=1.2)
    study.diagnosis = ["bank"]
    sc, drawn = sample_scenario(study, base, 0)
    assert drawn["mass_factor"] == 1.2
    assert sc.plant_robot.total_mass_kg == pytest.approx(1.2 * base.robot.total_mass_kg)
    assert sc.robot.total_mass_kg == base.robot.total_mass_kg
    loop = make_closed_loop(sc)
    assert loop.plant.model.params.total_mass_kg == sc.plant_robot.total_mass_kg
    assert loop.model.params.total_mass_kg == base.robot.total_mass_kg
    row = runner.run_sample(study, base, 0)
    assert row["status"] == "ok", row.get("error")


@contextlib.contextmanager
def _unreachable_scheduler(kind):
    """A 127.0.0.1 address that is no Dask scheduler, held for the block:
    "refused", a port bound but not listening (held, so no other process
    can take it); "silent", a port that accepts and never speaks."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        if kind == "silent":
            s.listen()
        yield f"tcp://127.0.0.1:{s.getsockname()[1]}"


def _refused_before_writing(out, *args, **env):
    done = _cli(
        "study",
        "quick",
        "--out",
        str(out),
        "--quiet",
        *args,
        env={**os.environ, **env},
        timeout=300,  # a guard: the client used to wait for ever on "silent"
    )
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert not out.exists()  # connect, then write
    return lines[0]


@pytest.mark.parametrize("kind", ["refused", "silent"])
def test_an_unreachable_scheduler_is_one_line_and_no_folder(tmp_path, kind):
    with _unreachable_scheduler(kind) as address:
        line = _refused_before_writing(
            tmp_path / "out",
            "--scheduler",
            address,
            DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT="2s",
        )
    assert line.startswith(f"mecanum-ftc study: error: --scheduler {address}: ")
    assert "cannot connect" in line


def test_a_tls_scheduler_without_its_files_is_one_line_and_no_folder(tmp_path):
    with _unreachable_scheduler("refused") as address:
        tls = address.replace("tcp://", "tls://")
        line = _refused_before_writing(tmp_path / "out", "--scheduler", tls)
    assert f"--scheduler {tls}: a tls:// scheduler needs --tls-ca-file" in line
    key = tmp_path / "key.pem"
    key.write_text("")
    line = _refused_before_writing(
        tmp_path / "out",
        "--scheduler",
        address,
        "--tls-ca-file",
        str(key),
        "--tls-cert",
        str(key),
        "--tls-key",
        str(key),
    )
    assert "are for a tls:// scheduler" in line


@pytest.mark.parametrize(
    "form, value",
    [
        ("fixed", 0.6),
        ("uniform", [0.3, 0.7]),
        ("normal", [0.5, 0.1]),
        ("choice", [0.25, 0.75]),
    ],
)
def test_a_study_file_overrides_a_defaulted_number_with_any_form(tmp_path, form, value):
    # faults.effectiveness defaults to fixed: 0.5; the file's form replaces it.
    path = tmp_path / "study.yaml"
    path.write_text(
        f"name: override\nbase: scenario1\nsamples: 2\n"
        f"faults:\n  effectiveness: {{{form}: {json.dumps(value)}}}\n"
        f"robot:\n  mass_factor: {{{form}: {json.dumps(value)}}}\n"
    )
    study, _ = load_study(path)
    assert study.faults.effectiveness == Real(**{form: value})
    assert study.robot.mass_factor == Real(**{form: value})
    assert StudyConfig().faults.effectiveness == Real(fixed=0.5)  # untouched
    # Two forms in the file are still two forms.
    path.write_text(
        "faults:\n  effectiveness: {fixed: 0.4, uniform: [0.3, 0.7]}\n"
        if form != "fixed"
        else "faults:\n  effectiveness: {fixed: 0.4, choice: [0.3]}\n"
    )
    with pytest.raises(ValueError, match="effectiveness: give exactly one"):
        load_study(path)


def test_a_row_key_without_a_column_is_refused():
    from diagrams.study import rows

    with pytest.raises(ValueError, match="new_figure_s not in the study's columns"):
        rows.to_table([{"sample": 0, "status": "ok", "new_figure_s": 1.0}])


def test_a_run_over_its_wall_time_is_a_timeout_row():
    study, base = load_study("quick")
    study.timeout_s = 1e-9
    row = runner.run_sample(study, base, 0)
    assert row["status"] == "timeout"
    assert "by the wall-time limit of 1e-09 s" in row["error"]
    assert "reached_goal" not in row  # no summary: null in the table


def _mixed_outcomes(monkeypatch):
    """simulate_scenario in this process: sample 1 aborts (SystemExit), the
    run of sample 2 is stopped at once (a timeout row); the others run."""
    import diagrams.closed_loop

    real = diagrams.closed_loop.simulate_scenario

    def simulate_scenario(scenario, stop=None, **kwargs):
        if scenario.name.endswith("-00001"):
            raise SystemExit("Drake abort (injected by the test)")
        if scenario.name.endswith("-00002"):
            stop = lambda: True  # noqa: E731 - out of time at once
        return real(scenario, stop=stop, **kwargs)

    monkeypatch.setattr(diagrams.closed_loop, "simulate_scenario", simulate_scenario)


def test_study_rows_read_as_one_table_by_every_reader(tmp_path, monkeypatch):
    import dask.dataframe
    import pandas
    import pyarrow.dataset

    from diagrams.report import report
    from diagrams.study import rows as study_rows

    _mixed_outcomes(monkeypatch)
    study, base = load_study("quick")
    # The thesis's law leaves one of these runs short of its goal: a False
    # among the rows' reached_goal.
    base.controller = ControllerConfig(navigation="thesis")
    out = tmp_path / "mixed"
    counts = runner.execute(
        study, base, out, workers=1, limit=6, progress=False, echo=_quiet, flush_rows=2
    )
    assert counts == {"skipped": 0, "ok": 4, "failed": 2}
    # Three flushes of two rows, and the consolidated table.
    assert len(list((out / "rows").glob("part-*.parquet"))) == 3
    table = pq.read_table(out / "rows.parquet")
    assert table.schema == study_rows.SCHEMA
    assert table["status"].to_pylist() == [
        "ok",
        "failed",
        "timeout",
        "ok",
        "ok",
        "ok",
    ]
    arrived = table["reached_goal"].to_pylist()
    assert False in arrived and None in table["time_to_goal_s"].to_pylist()
    assert table["error"][1].as_py() == "SystemExit: Drake abort (injected by the test)"
    readers = {
        "dataset(rows/)": pyarrow.dataset.dataset(out / "rows").to_table(),
        "read_table(rows.parquet)": table,
        "read_table(rows/)": pq.read_table(out / "rows"),
    }
    for name, t in readers.items():
        assert sorted(t["sample"].to_pylist()) == list(range(6)), name
        assert t.schema == study_rows.SCHEMA, name
    frame = pandas.read_parquet(out / "rows.parquet")
    assert list(frame["sample"]) == list(range(6))
    assert list(frame.columns) == study_rows.SCHEMA.names
    for path in (out / "rows.parquet", out / "rows"):
        frame = dask.dataframe.read_parquet(str(path)).compute()
        assert sorted(frame["sample"]) == list(range(6))
    # `report DIR` from the folder alone: its figures, and counts that
    # match the rows.
    summary = report(out)
    for figure in study_report.FIGURES:
        assert (out / figure).stat().st_size > 0
    assert summary["runs"] == 6
    assert summary["status"] == {"failed": 1, "ok": 4, "timeout": 1}
    ok = [r for r in runner.read_rows(out) if r["status"] == "ok"]
    assert summary["success"]["successes"] == sum(
        1 for r in ok if r["reached_goal"] and not r["collided"]
    )
    # The final position (the failure map's) is where the final error is
    # measured from.
    for r in ok:
        assert math.hypot(
            r["final_x_m"] - r["goal_x"], r["final_y_m"] - r["goal_y"]
        ) == pytest.approx(r["final_position_error_m"], abs=1e-12)


def test_resume_reads_the_flushes_of_an_unfinished_study(tmp_path):
    study, base = load_study("quick")
    out = tmp_path / "unfinished"
    runner.execute(study, base, out, workers=1, limit=2, progress=False, echo=_quiet)
    # As a crash leaves it: flushes in rows/, no rows.parquet.
    (out / "rows.parquet").unlink()
    assert runner.completed_samples(out) == {0, 1}
    counts = runner.execute(
        study, base, out, workers=1, limit=3, resume=True, progress=False, echo=_quiet
    )
    assert counts == {"skipped": 2, "ok": 1, "failed": 0}
    assert [r["sample"] for r in runner.read_rows(out)] == [0, 1, 2]


def test_study_sample_writes_the_run_of_that_row(tmp_path):
    study, base = load_study("quick")
    done = _cli("study", "quick", "--sample", "4", "--out", str(tmp_path / "s4"))
    assert done.returncode == 0, done.stderr
    printed = json.loads(done.stdout)
    _, drawn = sample_scenario(study, base, 4)
    assert printed["sample"] == drawn
    summary = json.loads((tmp_path / "s4" / "summary.json").read_text())
    assert summary["scenario"] == "quick-00004"
    row = runner.run_sample(study, base, 4)
    assert row["status"] == "ok", row.get("error")
    flat = {}
    from diagrams.study.rows import flatten

    flatten("", summary, flat)
    compared = [k for k in flat if k in row and k not in WALL_TIME]
    assert len(compared) > 20
    for key in compared:
        # The same run; its last bits may differ (the CLI's progress bar
        # and Ctrl-C handler step with it).
        value = flat[key]
        expected = pytest.approx(value, rel=1e-9) if isinstance(value, float) else value
        assert row[key] == expected, key
    bad = _cli("study", "quick", "--sample", "20", "--out", str(tmp_path / "s20"))
    assert bad.returncode == 2 and "--sample must be in 0..19" in bad.stderr
    assert not (tmp_path / "s20").exists()


def test_a_failing_call_of_run_calls_is_a_call_failed():
    from diagrams.parallel import CallFailed, run_calls

    results = run_calls([(_exit, ("Drake abort",)), (math.sqrt, (4.0,))], workers=1)
    assert isinstance(results[0], CallFailed)
    assert results[0].error == "SystemExit: Drake abort"
    assert results[1] == 2.0
    with pytest.raises(KeyboardInterrupt):
        run_calls([(_interrupt, ())], workers=1)


def _exit(message):
    raise SystemExit(message)


def _interrupt():
    raise KeyboardInterrupt


def test_a_failing_fault_matrix_case_is_recorded_as_failed(tmp_path, monkeypatch):
    import diagrams.closed_loop
    from diagrams import fault_matrix

    def abort(scenario, **kwargs):
        raise SystemExit("Drake abort (injected by the test)")

    monkeypatch.setattr(diagrams.closed_loop, "simulate_scenario", abort)
    case = fault_matrix.default_cases()[0]
    lines = []
    runs = fault_matrix.run_cases([case], echo=lines.append, workers=1)
    assert runs == [
        fault_matrix.CaseFailed(
            case.name, "SystemExit: Drake abort (injected by the test)"
        )
    ]
    assert lines[-1].startswith(case.name) and "failed: SystemExit" in lines[-1]
    summary = fault_matrix.write_fault_matrix(tmp_path, runs)
    assert summary["passed"] is False and summary["cases"] == {case.name: False}
    report = json.loads((tmp_path / fault_matrix.REPORT).read_text())
    assert report["cases"][case.name]["error"].startswith("SystemExit: Drake abort")
    # The report is made again from the folder alone.
    assert fault_matrix.report_fault_matrix(tmp_path) == summary


def test_a_failing_diagnose_run_is_listed_as_failed(tmp_path, monkeypatch, capsys):
    import diagrams.diagnosis
    from diagrams.cli import main

    real = diagrams.diagnosis._simulate

    def simulate(config, directions, faulty_wheels, *args):
        if tuple(faulty_wheels) == (2,) and directions[0] == "1a":
            raise SystemExit("Drake abort (injected by the test)")
        return real(config, directions, faulty_wheels, *args)

    monkeypatch.setattr(diagrams.diagnosis, "_simulate", simulate)
    out = tmp_path / "diagnose"
    status = main(
        ["diagnose", "--strategy", "tables", "--workers", "1", "--quiet"]
        + ["--out", str(out)]
    )
    assert status == 1
    printed = json.loads(capsys.readouterr().out)
    assert printed["failed_runs"] == 1
    report = json.loads((out / "diagnosis.json").read_text())
    assert report["failed_runs"] == [
        {
            "strategy": "tables",
            "faulty": [2],
            "direction": "1a",
            "error": "SystemExit: Drake abort (injected by the test)",
        }
    ]
    total = len(diagrams.diagnosis.matrix_calls("tables"))
    assert len(report["tables"]["runs"]) == total - 1


def test_finished_rows_are_flushed_by_count_and_by_time(tmp_path):
    from diagrams.study import rows as study_rows

    (tmp_path / "rows").mkdir()
    by_count = runner.RowWriter(tmp_path, flush_rows=2, flush_s=math.inf)
    for i in range(3):
        by_count.add({"sample": i, "status": "ok"})
    assert len(list((tmp_path / "rows").glob("part-*.parquet"))) == 1
    by_count.flush()
    # flush_s = 0: every finished row is due at once.
    by_time = runner.RowWriter(tmp_path, flush_rows=100, flush_s=0.0)
    by_time.add({"sample": 3, "status": "ok"})
    parts = sorted((tmp_path / "rows").glob("part-*.parquet"))
    assert [p.name for p in parts] == [f"part-0000{k}.parquet" for k in range(3)]
    assert not list((tmp_path / "rows").glob(".*"))  # no temporary file left
    assert study_rows.read_table(tmp_path)["sample"].to_pylist() == [0, 1, 2, 3]


def test_a_fault_that_never_struck_is_scored_against_a_healthy_base():
    # A robot that stalled before covering its fault's progress share never
    # had the fault: healthy is then the right verdict, the drawn set wrong.
    def row(isolated):
        return {
            "status": "ok",
            "reached_goal": False,
            "collided": False,
            "fault_set": "1+4",
            "fault_kind": "loss",
            "diagnosis": "bank",
            "fault_progress": 0.7,
            "faults.strike_time_s": None,
            "time_to_goal_s": None,
            "diagnosis.isolated_wheels": isolated,
        }

    assert [diagnosis_correct(row(w)) for w in ("", "1,4", "1")] == [True, False, False]
    struck = {**row("1,4"), "faults.strike_time_s": 3.0}
    assert diagnosis_correct(struck) is True
