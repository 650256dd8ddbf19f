import numpy as np
import pytest


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: long studies, deselected unless --runslow"
    )


def pytest_addoption(parser):
    parser.addoption(
        "--runslow", action="store_true", help="also run tests marked slow"
    )


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow study: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def diagnosis_report(tmp_path_factory):
    """`mecanum-ftc diagnose` as shipped (both strategies, each the 44-run
    matrix of every fault set from every first direction, seed 0) plus one
    false-alarm run, in this process: run once for the tests that read it.
    Returns (its output folder, its diagnosis.json)."""
    import contextlib
    import io
    import json

    from diagrams.cli import main

    out = tmp_path_factory.mktemp("diagnosis") / "both"
    argv = ["diagnose", "--false-alarm-runs", "1", "--workers", "1", "--quiet"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([*argv, "--out", str(out)]) == 0
    return out, json.loads((out / "diagnosis.json").read_text())
