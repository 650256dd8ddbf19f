"""replay.html in a real browser: Debian's headless Chromium loads it with no
JavaScript error, draws the scene and, at the end of a run with a fault,
the failed wheel's marker (`.ci/run` installs the browser)."""

import os
import re
import shutil
import signal
import subprocess
import sys

import cv2
import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

#: Console lines that report a JavaScript error (uncaught exceptions and
#: console.error of Error objects), as Chromium logs them.
_JS_ERROR = re.compile(r"CONSOLE.*\"(Uncaught|\w*Error\b)")


@pytest.fixture(scope="module")
def replay_page(tmp_path_factory):
    out = tmp_path_factory.mktemp("browser") / "run"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "diagrams",
            "simulate",
            "scenario2",
            "--duration",
            "6",
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    return out / "replay.html"


def _screenshot(page, shot):
    """Chromium's screenshot of `page` once its animation has played
    (15 s of virtual time: the 6 s replays hold their last frame); returns
    the image (BGR) and the browser's log.

    WebGL runs on ANGLE's SwiftShader: with the older `--disable-gpu
    --use-gl=swiftshader` the virtual time budget never ran out in 3 of 20
    runs here (no screenshot, the browser idle until killed; seen twice in
    CI), against none in 52 with ANGLE. Should a browser still hang, its
    whole process group is killed and the screenshot taken again, once.
    Each call gets its own profile folder: with the shared default profile a
    second browser started while the first is still shutting down hands its
    page to that dying process and waits forever. /dev/shm is small in
    containers, hence the flag."""
    for attempt in range(2):
        profile = shot.with_name(f"{shot.stem}-profile-{attempt}")
        command = [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            f"--user-data-dir={profile}",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-dev-shm-usage",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--window-size=900,700",
            "--virtual-time-budget=15000",
            "--enable-logging=stderr",
            "--v=0",
            f"--screenshot={shot}",
            page.as_uri(),
        ]
        browser = subprocess.Popen(
            command,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        try:
            _, log = browser.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(browser.pid, signal.SIGKILL)
            _, log = browser.communicate()
            continue
        break
    assert shot.is_file(), log[-2000:]
    return cv2.imread(str(shot)), log


_NO_BROWSER = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no Chromium on this machine: "
    "apt-get install chromium (.ci/run does) to run the browser test",
)


@_NO_BROWSER
def test_replay_loads_in_chromium_and_draws_the_scene(replay_page, tmp_path):
    image, log = _screenshot(replay_page, tmp_path / "replay.png")
    errors = [line for line in log.splitlines() if _JS_ERROR.search(line)]
    assert not errors, errors
    assert image.shape[:2] == (700, 900)
    # Not blank: the floor, the robot and the obstacles make it far from one
    # colour, and the obstacles are drawn in red.
    pixels = image.reshape(-1, 3).astype(int)
    _, counts = np.unique(pixels // 16, axis=0, return_counts=True)
    assert counts.max() < 0.8 * len(pixels)
    b, g, r = pixels.T
    assert np.count_nonzero((r > 150) & (g < 90) & (b < 90)) > 200


def _cyan(image) -> int:
    """Pixels of the replay's cyan (the diagnosis's marker), lit or shaded."""
    b, g, r = image.reshape(-1, 3).astype(int).T
    return int(np.count_nonzero((r < 130) & (g > 150) & (b > 140) & (g - r > 50)))


@_NO_BROWSER
def test_replay_shows_the_failed_and_diagnosed_wheel(replay_page, tmp_path):
    """Scenario 2's wheel 1 fails at 5 s and the oracle reports it at once:
    the last frame (6 s) shows its marker. The same run replayed without
    the fault is the reference: the marker is all that differs."""
    from diagrams.analysis.logs import Logs
    from diagrams.scenario import load_scenario
    from diagrams.viz.replay import write_replay

    run = replay_page.parent
    scenario = load_scenario(run / "scenario.yaml")
    logs = Logs.load(run / "logs.npz")
    plain = tmp_path / "plain.html"
    write_replay(
        plain,
        logs.time,
        logs["pose"],
        logs["wheel_angles"],
        scenario.workspace.build(),
        scenario.robot,
        goal=scenario.goal,
    )
    faulty, _ = _screenshot(replay_page, tmp_path / "faulty.png")
    healthy, _ = _screenshot(plain, tmp_path / "plain.png")
    # The marker is a few hundred pixels at the default view; the axes
    # triad at the origin has some of the same colour in both.
    assert _cyan(faulty) - _cyan(healthy) > 40
    changed = np.any(np.abs(faulty.astype(int) - healthy.astype(int)) > 40, axis=2)
    assert 40 < np.count_nonzero(changed) < 0.02 * changed.size
