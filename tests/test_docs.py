"""The README's reference sections hold what the code does: the scenario
fields (path, default) against the loader, the outputs against real runs'
folders and logs.npz, the Python API example run as written, and the
shipped example parameter file."""

import contextlib
import io
import os
import pathlib
import re

import numpy as np
import yaml

from diagrams import docs, report
from diagrams.analysis.logs import RECORDS, SIGNALS, Logs
from diagrams.builders import exported_outputs
from diagrams.cli import main
from diagrams.closed_loop import make_closed_loop
from diagrams.scenario import load_scenario
from diagrams.viz.figures import PLANT_FIGURES, SCENARIO_FIGURES
from systems.model.parameters import YoubotParameters, load_parameters

README = pathlib.Path(__file__).resolve().parent.parent / "README.md"


def test_generated_readme_blocks_and_example_parameters_are_current():
    assert docs.stale() == [], "run: python -m diagrams.docs"


def test_a_stale_block_is_detected(tmp_path):
    text = README.read_text()
    readme = tmp_path / "README.md"
    readme.write_text(text.replace("| `duration_s` |", "| `duration` |"))
    assert docs.stale(readme=readme) == [str(readme)]
    missing = tmp_path / "none.yaml"
    assert str(missing) in docs.stale(parameters=missing)


def _leaf_rows():
    return [r for r in docs.scenario_rows() if not r.section]


def test_every_scenario_field_has_a_meaning_and_a_row():
    rows = docs.scenario_rows()
    assert all(r.description for r in rows), [r.path for r in rows if not r.description]

    # Every key the scenario writes (scenario.yaml of a run) has a row.
    def keys(data, prefix=""):
        for key, value in data.items():
            if isinstance(value, dict):
                yield from keys(value, f"{prefix}{key}.")
            else:
                yield prefix + key

    from pydrake.common.yaml import yaml_dump_typed

    dumped = yaml.safe_load(yaml_dump_typed(load_scenario("scenario2")))
    paths = {r.path for r in _leaf_rows()} | {r.path for r in rows}
    assert set(keys(dumped)) <= paths


def test_units_come_from_brackets_or_suffixes():
    assert docs.field_unit("duration_s", "") == "s"
    assert docs.field_unit("gravity_mps2", "") == "m/s^2"
    assert docs.field_unit("torque_limit_Nm", "") == "N m"
    assert docs.field_unit("start", "pose [x, y, theta] [m, m, rad]") == "m, m, rad"
    assert docs.field_unit("seed", "") == "-"


# ------------------------------------------------------------------ outputs
def _signal_keys(run: str, conditions=()) -> set[str]:
    return {
        k
        for k, s in SIGNALS.items()
        if run in s.runs and (s.only is None or s.only in conditions)
    }


def _record_keys(run: str, conditions=()) -> set[str]:
    keys = {k for k, (_, runs, _) in RECORDS.items() if run in runs}
    if "camera.enabled" not in conditions:
        keys.discard("camera_frame_times_s")
    return keys


def _check_logs(path, run, conditions=()):
    logs = Logs.load(path)
    assert set(logs.signals) == _signal_keys(run, conditions)
    assert set(logs.records) == _record_keys(run, conditions)
    assert logs.time.ndim == 1
    for key, values in logs.signals.items():
        assert values.shape == (len(logs.time), len(SIGNALS[key].columns)), key
    return logs


def test_simulate_writes_the_documented_files_and_logs(tmp_path):
    out = tmp_path / "s2"
    args = ["simulate", "scenario2", "--diagnosis", "bank", "--duration", "1"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([*args, "--out", str(out), "--quiet"]) == 0
    assert set(os.listdir(out)) == set(report.SCENARIO_FILES) | set(SCENARIO_FIGURES)
    logs = _check_logs(out / "logs.npz", "scenario", ("diagnosis: bank",))
    assert np.allclose(np.diff(logs.time), 0.01)


def test_the_closed_loops_export_the_documented_signals():
    """Oracle, bank and camera loops (built, not simulated): each output is
    a documented signal of its width, logged under that condition."""
    for changes, conditions in (
        ({}, ()),
        ({"diagnosis": "bank"}, ("diagnosis: bank",)),
        ({"camera": True}, ("camera.enabled",)),
    ):
        scenario = load_scenario("scenario1")
        if changes.pop("camera", False):
            scenario.camera.enabled = True
        for key, value in changes.items():
            setattr(scenario, key, value)
        ports = exported_outputs(make_closed_loop(scenario).diagram)
        assert set(ports) == _signal_keys("scenario", conditions)
        for name, port in ports.items():
            assert port.size() == len(SIGNALS[name].columns), name


def test_plant_with_the_example_parameters_writes_the_documented_outputs(tmp_path):
    example = pathlib.Path(str(docs.EXAMPLE_PARAMETERS))
    assert load_parameters(example) == YoubotParameters()
    out = tmp_path / "plant"
    args = ["plant", "--params", str(example), "--duration", "0.5"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([*args, "--out", str(out), "--quiet"]) == 0
    assert set(os.listdir(out)) == set(report.PLANT_FILES) | set(PLANT_FIGURES)
    assert load_parameters(out / "parameters.yaml") == load_parameters(example)
    _check_logs(out / "logs.npz", "plant")


def test_the_example_parameter_file_documents_every_field():
    text = pathlib.Path(str(docs.EXAMPLE_PARAMETERS)).read_text()
    for name in docs.field_docs(YoubotParameters):
        assert re.search(rf"^#? ?{name}:", text, re.M), name
    # Uncommenting the unset field's line is valid.
    data = yaml.safe_load(text.replace("# mu_kinetic: null", "mu_kinetic: null"))
    assert data["mu_kinetic"] is None


def test_readme_names_the_shipped_parameter_file():
    text = README.read_text()
    assert "youbot.yaml" in text
    for path in re.findall(r"--params (\S+\.yaml)", text):
        assert (README.parent / path).is_file(), path


# --------------------------------------------------------------- Python API
def test_the_readme_python_api_example_runs_as_written():
    text = README.read_text()
    block = re.search(
        r"<!-- BEGIN api-example -->\n```python\n(.*?)```\n<!-- END api-example -->",
        text,
        re.S,
    )
    assert block, "README has no api-example block"
    namespace = {"__name__": "readme_example"}
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(block.group(1), "README.md api-example", "exec"), namespace)
    logs, scenario = namespace["logs"], namespace["scenario"]
    # It starts where the scenario says (SetPose) and reaches the goal with
    # wheel 3 dead.
    np.testing.assert_allclose(logs["pose"][0], scenario.start, atol=1e-9)
    assert namespace["distance"][-1] < scenario.position_tolerance_m
    after = logs.time > scenario.faults.time_s + 0.1
    assert np.abs(logs["applied_torque"][after, 2]).max() < 1e-6
    assert np.all(logs["fault_state"][after] == [0, 0, 1, 0])
    # What the README says it prints.
    claim = re.search(r"It prints `(distance to the goal: [^`]+)`", text).group(1)
    assert claim in printed.getvalue()
