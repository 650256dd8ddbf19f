"""The report's figures say what they show: every line, bound and shading
has a legend entry that can be seen, every time plot marks the fault and
the time to goal, and diagnosis.png sets the believed fault state against
the truth. Built from synthetic logs whose events are known by
construction (no simulation)."""

import copy

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure

from diagrams.analysis.logs import Logs
from diagrams.analysis.scenario import time_to_goal
from diagrams.scenario import load_scenario
from diagrams.viz import plots
from diagrams.viz.figures import (
    diagnosis_figure,
    plant_figures,
    scenario_figures,
    true_fault_state,
)
from systems.model.faults import HYPOTHESES
from systems.model.parameters import YoubotParameters

GOAL_TIME = 6.0  # the synthetic robot jumps onto the goal at 6 s
ISOLATION_TIME = 5.5  # and the diagnosis holds wheel 1 faulty from 5.5 s


def _logs(scenario, *, isolated=(1,), bank=False, motion_request=False):
    t = np.round(np.arange(0.0, 10.0 + 1e-9, 0.01), 10)
    n = len(t)
    at_goal = t >= GOAL_TIME
    pose = np.where(at_goal[:, None], scenario.goal, scenario.start)
    modes = np.zeros((n, 4))
    modes[(t >= 2.0) & (t < 2.5), 2] = 1  # wheel 3 slips from 2 to 2.5 s
    fault_state = np.zeros((n, 4))
    for w in isolated:
        fault_state[t >= ISOLATION_TIME, w - 1] = 1.0
    signals = {
        "pose": pose,
        "body_velocity": np.zeros((n, 3)),
        "wheel_speeds": np.zeros((n, 4)),
        "wheel_angles": np.zeros((n, 4)),
        "contact_forces": np.zeros((n, 8)),
        "slip_velocities": np.zeros((n, 4)),
        "wheel_modes": modes,
        "applied_torque": np.zeros((n, 4)),
        "torque_command": np.zeros((n, 4)),
        "fault_state": fault_state,
    }
    if bank:
        L = np.zeros((n, len(HYPOTHESES)))
        L[:, 1] = 40.0 * (t - 5.0).clip(0.0)  # hypothesis {1} takes the lead
        signals["log_likelihoods"] = L
        ambiguity = np.ones((n, len(HYPOTHESES)))  # all tied ...
        ambiguity[t >= 1.0] = 0.0
        ambiguity[t >= 1.0, 0] = 1.0  # ... until "none" leads alone
        signals["ambiguity"] = ambiguity
    if motion_request:
        signals["motion_request"] = ((t > 3) & (t < 4)).astype(float)[:, None]
    return Logs(t, signals, {"mode_switches": 2, "wall_time_s": 1.0})


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("scenario2")  # wheel 1 fails at 5 s


def _vlines(ax, x):
    """The labels of the vertical lines of `ax` at `x`."""
    return [
        line.get_label()
        for line in ax.get_lines()
        if len(line.get_xdata()) == 2 and np.allclose(line.get_xdata(), x)
    ]


def test_synthetic_goal_time(scenario):
    assert time_to_goal(scenario, _logs(scenario)) == GOAL_TIME


def test_every_time_plot_marks_the_fault_and_the_time_to_goal(scenario):
    logs = _logs(scenario, bank=True, motion_request=True)
    figures = scenario_figures(scenario, logs)
    time_plots = {k: v for k, v in figures.items() if k != "workspace.png"}
    assert len(time_plots) == 7
    for name, fig in time_plots.items():
        for ax in fig.axes:
            assert any(
                label.startswith("goal reached (6.00 s)")
                for label in _vlines(ax, GOAL_TIME)
            ), (name, ax.get_ylabel())
            assert "fault (5 s)" in _vlines(ax, scenario.faults.time_s), name


def test_no_goal_line_when_the_goal_is_not_reached(scenario):
    logs = _logs(scenario)
    logs.signals["pose"] = np.tile(scenario.start, (len(logs.time), 1))
    fig = scenario_figures(scenario, logs)["pose.png"]
    assert not any("goal" in line.get_label() for line in fig.axes[0].get_lines())
    assert (
        "goal not reached"
        in scenario_figures(scenario, logs)["workspace.png"].axes[0].get_title()
    )


def _legend_labels(fig):
    return [
        t.get_text()
        for ax in fig.axes
        if ax.get_legend()
        for t in ax.get_legend().get_texts()
    ]


def test_limits_and_slip_shading_have_legend_entries(scenario):
    figures = scenario_figures(scenario, _logs(scenario))
    assert "torque limit $\\pm$5 N m" in _legend_labels(figures["torques.png"])
    friction = _legend_labels(figures["friction.png"])
    limit = scenario.robot.friction_limit_N
    assert f"friction limit $\\pm\\mu_s F_N$ = $\\pm${limit:.1f} N" in friction
    # Wheel 1 (the first panel, where the legend sits) never slips; the
    # entry is there all the same, in the shading's colour.
    assert "a wheel slips (shaded)" in friction
    legend = figures["friction.png"].axes[0].get_legend()
    handle = legend.legend_handles[
        [t.get_text() for t in legend.get_texts()].index("a wheel slips (shaded)")
    ]
    shaded = [p for p in figures["friction.png"].axes[2].patches]
    assert shaded, "wheel 3's slip is shaded"
    np.testing.assert_allclose(handle.get_facecolor(), shaded[0].get_facecolor())


def test_plant_figures_label_their_limits_and_shading():
    params = YoubotParameters()
    logs = _logs(load_scenario("scenario1"))
    logs.signals["power"] = np.zeros((len(logs.time), 3))
    figures = plant_figures(params, logs)
    labels = _legend_labels(figures["motion.png"])
    assert "a wheel slips (shaded)" in labels
    assert "torque limit $\\pm$5 N m" in labels
    assert "path" in _legend_labels(figures["path.png"])
    assert figures["wheel_modes.png"].axes[0].get_title().startswith("plant run")


def _pixels(fig, artist):
    """The RGB pixels of `fig` (rendered) inside `artist`'s bounding box."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    image = np.asarray(canvas.buffer_rgba())[:, :, :3] / 255.0
    # A line's box has no height: widen it by its stroke (4 px).
    box = artist.get_window_extent(canvas.get_renderer()).expanded(1.0, 1.0)
    height = image.shape[0]
    rows = slice(int(height - box.y1) - 4, int(np.ceil(height - box.y0)) + 4)
    cols = slice(int(box.x0), int(np.ceil(box.x1)))
    return image[rows, cols].reshape(-1, 3)


def test_the_path_legend_entry_shows_on_the_white_legend(scenario):
    fig = scenario_figures(scenario, _logs(scenario))["workspace.png"]
    legend = fig.axes[0].get_legend()
    labels = [t.get_text() for t in legend.get_texts()]
    assert {"path", "obstacle", "start", "goal", "fault"} <= set(labels)
    assert any(label.startswith("no room for the robot") for label in labels)
    handle = legend.legend_handles[labels.index("path")]
    pixels = _pixels(fig, handle)
    luminance = pixels.mean(axis=1)
    # A white line with a dark outline: both show against the white box.
    assert (luminance < 0.35).sum() >= 10
    assert (luminance > 0.95).sum() >= 5


def test_wheel_modes_names_the_scenario_and_marks_the_fault(scenario):
    fig = scenario_figures(scenario, _logs(scenario))["wheel_modes.png"]
    ax = fig.axes[0]
    assert ax.get_title().startswith("scenario2: wheel modes")
    assert "fault (5 s)" in _vlines(ax, 5.0)


def test_true_fault_state_is_the_injected_fault(scenario):
    t = np.array([0.0, 4.99, 5.0, 7.0])
    np.testing.assert_array_equal(
        true_fault_state(scenario, t),
        [[0, 0, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]],
    )


def test_hypothesis_leads_against_the_best_rival():
    L = np.array([[0.0, 1.0, 3.0], [5.0, 5.0, 1.0]])
    np.testing.assert_allclose(
        plots.hypothesis_leads(L), [[-3.0, -2.0, 2.0], [0.0, 0.0, -4.0]]
    )


def test_a_conclusion_no_hypothesis_reaches_never_leads():
    # The bank's conclusion_log_likelihoods: -inf for a fault set that no
    # hypothesis concludes. A leader without a finite rival is drawn at the
    # top of a finite axis; -inf entries at the floor.
    inf = np.inf
    L = np.array([[0.0, -inf, -1.0], [0.0, -inf, -inf], [-30.0, -inf, 0.0]])
    fig = Figure()
    ax = fig.subplots()
    plots.plot_hypothesis_leads(ax, np.arange(3.0), L, ["a", "b", "c"], 12.0)
    low, high = ax.get_ylim()
    assert np.isfinite(low) and np.isfinite(high)
    lines = {line.get_label(): line.get_ydata() for line in ax.get_lines()}
    assert lines["a"][1] == pytest.approx(high / 1.05)  # unopposed
    np.testing.assert_allclose(lines["a"][[0, 2]], [1.0, -30.0])
    assert np.all(lines["other hypotheses"] == pytest.approx(-36.0))  # "b"


def test_diagnosis_figure_of_the_oracle_is_one_panel(scenario):
    fig = diagnosis_figure(scenario, _logs(scenario))
    (ax,) = fig.axes
    assert fig._suptitle.get_text() == (
        "scenario2: diagnosis by the oracle: isolated 1 at 5.50 s (correct); "
        "wheel 1 failed (loss) at 5 s"
    )
    assert "isolated (5.50 s)" in _vlines(ax, ISOLATION_TIME)
    assert "fault (5 s)" in _vlines(ax, 5.0)
    # Wheel 1's band (the top one) holds the truth (red, from 5 s) and the
    # belief (a black step, up from 5.5 s).
    believed = [line for line in ax.get_lines() if line.get_drawstyle() == "steps-post"]
    assert len(believed) == 4
    top = max(believed, key=lambda line: np.max(line.get_ydata()))
    y, x = np.asarray(top.get_ydata()), np.asarray(top.get_xdata())
    np.testing.assert_array_equal(y - y.min(), (x >= ISOLATION_TIME).astype(float))
    truth = [c for c in ax.collections if c.get_label() == "failed (truth)"]
    assert truth and np.allclose(
        truth[0].get_facecolor()[0][:3], to_rgba("tab:red")[:3]
    )


def test_diagnosis_figure_of_the_bank_shows_its_evidence(scenario):
    scenario = copy.deepcopy(scenario)
    scenario.diagnosis = "bank"
    logs = _logs(scenario, bank=True, motion_request=True)
    fig = diagnosis_figure(scenario, logs)
    state, evidence, request = fig.axes
    labels = [t.get_text() for t in evidence.get_legend().get_texts()]
    assert "1 (true)" in labels and "decision margin (12)" in labels
    assert "ambiguity margin (-4)" in labels
    # Inconclusive (hatched) while every hypothesis is tied: 0 to 1 s.
    hatched = [p for p in state.patches if p.get_hatch()]
    assert len(hatched) == 1
    span = hatched[0]
    assert span.get_x() == pytest.approx(0.0)
    assert span.get_x() + span.get_width() == pytest.approx(1.0)
    assert request.get_ylabel() == "motion\nrequest"


def test_diagnosis_title_says_when_it_is_wrong_or_absent(scenario):
    wrong = diagnosis_figure(scenario, _logs(scenario, isolated=(2,)))
    assert "isolated 2 at 5.50 s (WRONG); wheel 1 failed (loss) at 5 s" in (
        wrong._suptitle.get_text()
    )
    none = diagnosis_figure(scenario, _logs(scenario, isolated=()))
    assert "nothing isolated; wheel 1 failed (loss) at 5 s" in none._suptitle.get_text()


def test_robustness_bars_stack_to_the_whole_of_the_faulty_runs():
    # Correct, reported healthy and inconclusive shares on one bar per case
    # and strategy; a case a strategy did not run has no bar.
    def summary(correct, healthy, inconclusive, alarms):
        return {
            "faulty_runs_correct": correct,
            "faulty_runs": 40,
            "faulty_runs_reported_healthy": healthy,
            "inconclusive": inconclusive,
            "runs": 44,
            "fault_free_runs": 60,
            "false_alarms": alarms,
            "detection_delay_p95_s": 0.4,
            "isolation_time_p95_s": None,
        }

    results = {
        "a": {"tables": summary(40, 0, 0, 0), "bank": summary(30, 4, 6, 3)},
        "b": {"bank": summary(40, 0, 0, 0)},
    }
    fig = Figure()
    axes = fig.subplots(1, 3)
    plots.plot_diagnosis_robustness(axes, results)
    heights = [p.get_height() for p in axes[0].patches]
    # bank (sorted first): a, b correct; healthy; inconclusive; then tables.
    np.testing.assert_allclose(heights[:2], [0.75, 1.0])
    np.testing.assert_allclose(heights[2:4], [0.1, 0.0])
    np.testing.assert_allclose(heights[4:6], [6 / 104, 0.0])
    assert np.isnan(heights[7])  # tables did not run case b
    np.testing.assert_allclose(axes[1].patches[0].get_height(), 3 / 60)


def _study_folder(tmp_path):
    """A folder of the shipped arrival study with hand-made rows (no
    simulation): per layout k, k + 1 stalled runs (with a final position),
    one arrived, and for layout 0 also a failed run (no final position);
    one infeasible row of layout 1 (no start, no goal)."""
    from pydrake.common.yaml import yaml_dump_typed

    from diagrams.study import rows as study_rows
    from diagrams.study.config import load_study
    from diagrams.study.runner import BASE_FILE, STUDY_FILE

    study, base = load_study("arrival")
    (tmp_path / STUDY_FILE).write_text(yaml_dump_typed(study))
    (tmp_path / BASE_FILE).write_text(yaml_dump_typed(base))
    rows = []

    def add(layout, status="ok", reached=False, final=True, placed=True):
        k = len(rows)
        row = {"sample": k, "status": status, "obstacle_layout": layout}
        row["fault_set"] = "none"
        if placed:
            row |= {"start_x": -1.0, "start_y": 0.1 * layout, "goal_x": 1.5}
            row |= {"goal_y": -0.1 * layout}
        if status == "ok":
            row |= {"reached_goal": reached, "collided": False}
            row |= {"final_position_error_m": 0.0 if reached else 1.0}
            if final:
                row |= {"final_x_m": 0.5, "final_y_m": 1.0 + 0.05 * k}
        rows.append(row)

    for layout in range(len(study.obstacle_layouts)):
        for _ in range(layout + 1):
            add(layout)
        add(layout, reached=True)
    add(0, status="failed", final=False)
    add(1, status="infeasible", placed=False)
    study_rows._write_atomically(
        study_rows.to_table(rows), str(tmp_path / study_rows.ROWS_FILE)
    )
    return study, base, rows


def test_the_failure_figure_maps_each_layout_and_its_failed_runs(tmp_path):
    from diagrams.study.report import (
        outcome,
        plot_failures,
        study_world,
        write_study_report,
    )

    study, base, rows = _study_folder(tmp_path)
    summary = write_study_report(tmp_path)
    assert (tmp_path / "study_failures.png").stat().st_size > 0
    assert summary["outcomes"]["stalled"] == sum(range(1, 8))
    # The world comes from the folder's study.yaml and base_scenario.yaml.
    layouts, workspace, robot_radius = study_world(tmp_path)
    assert list(layouts.values()) == study.obstacle_layouts
    assert robot_radius == base.robot.robot_radius_m
    fig = Figure(figsize=(12, 13), layout="constrained")
    panels = plot_failures(fig, rows, layouts, workspace, robot_radius)
    assert len(panels) == len(fig.axes) == len(study.obstacle_layouts)
    for k, ax in enumerate(panels):
        circles = {}
        for p in ax.patches:
            circles.setdefault(p.get_gid(), []).append((*p.center, p.radius))
        obstacles = study.obstacle_layouts[k]
        expected = [(*o.center, o.radius) for o in obstacles]
        np.testing.assert_allclose(circles["obstacle"], expected)
        inflated = [(x, y, r + robot_radius) for x, y, r in expected]
        np.testing.assert_allclose(circles["inflated obstacle"], inflated)
        np.testing.assert_allclose(
            circles["wall"], [(*workspace.center, workspace.radius)]
        )
        np.testing.assert_allclose(
            circles["inflated wall"],
            [(*workspace.center, workspace.radius - robot_radius)],
        )
        assert ax.get_aspect() == 1.0
        # One start (o), goal (*) and final position (x) per failed run
        # drawn with this layout; none of the arrived.
        mine = [r for r in rows if r["obstacle_layout"] == k]
        placed = [r for r in mine if outcome(r) != "arrived" and "start_x" in r]
        markers = [line.get_marker() for line in ax.lines]
        assert markers.count("o") == markers.count("*") == len(placed)
        assert markers.count("x") == sum("final_x_m" in r for r in placed)
        assert ax.get_title().startswith(f"layout {k} ({len(obstacles)} obstacles)")
    assert "1 failed" in panels[0].get_title()
    assert "1 infeasible" in panels[1].get_title()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    # The outcomes drawn, with their counts (infeasible runs have no place).
    assert labels[:3] == ["stalled (28)", "failed (1)", "start"]
