"""Draws docs/figures/robot_link.png: the robot and drive processes and the
LCM messages between them (README "Running on a robot").

    python scripts/robot_link_figure.py
"""

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

OUT = pathlib.Path(__file__).resolve().parent.parent / "docs/figures/robot_link.png"


def box(ax, x, y, w, h, title, lines, color):
    ax.add_patch(
        FancyBboxPatch(
            (x, y), w, h, boxstyle="round,pad=0.02", fc=color, ec="black", lw=1.2
        )
    )
    ax.text(
        x + w / 2,
        y + h - 0.06,
        title,
        ha="center",
        va="top",
        weight="bold",
        fontsize=10,
    )
    for i, line in enumerate(lines):
        ax.text(x + 0.04, y + h - 0.2 - 0.085 * i, line, va="top", fontsize=7.4)


def arrow(ax, y, left_to_right, label, detail):
    start, end = (2.65, y), (5.35, y)
    if not left_to_right:
        start, end = end, start
    ax.add_patch(
        FancyArrowPatch(start, end, arrowstyle="-|>", mutation_scale=16, lw=1.6)
    )
    ax.text(4.0, y + 0.05, label, ha="center", va="bottom", weight="bold", fontsize=8)
    ax.text(4.0, y - 0.05, detail, ha="center", va="top", fontsize=7)


def main():
    fig, ax = plt.subplots(figsize=(11, 4.6))
    ax.set_xlim(0, 8)
    ax.set_ylim(0, 2.45)
    ax.axis("off")
    box(
        ax,
        0.05,
        0.1,
        2.55,
        2.05,
        "mecanum-ftc drive",
        [
            "PoseReceiver (pose <= 150 ms old and valid,",
            "  else zero torque, MODE_ZERO, flagged)",
            "pose filter + wheel odometry (velocity)",
            "  -> NavigationFunctionController",
            "hypothesis bank (fault_state)",
            "CommandEncoder -> publisher, 200 Hz",
            "Ctrl-C / SIGTERM: sends MODE_STOP, then ends",
            "writes logs, summary (link stats), figures",
        ],
        "#dbe9f6",
    )
    box(
        ax,
        5.4,
        0.1,
        2.55,
        2.05,
        "mecanum-ftc robot (or a real driver)",
        [
            "CommandReceiver + watchdog: command > 50 ms",
            "  old -> safe state: wheel-velocity loop to",
            "  zero, |tau| <= 1.45 N m and the motor curve",
            "fault injection -> motors -> slip plant",
            "noisy pose source, 30 Hz",
            "WheelStatusEncoder, 100 Hz",
            "Ctrl-C / SIGTERM: brakes to rest, then ends",
            "writes logs, summary (watchdog_stops)",
        ],
        "#f6e7db",
    )
    arrow(
        ax,
        1.7,
        True,
        "MECANUM_WHEEL_COMMAND\nwheel_command_t (200 Hz)",
        "utime, sequence, control_mode,\ntorque_Nm[4], velocity_radps[4]",
    )
    arrow(
        ax,
        1.1,
        False,
        "MECANUM_POSE\npose_t (30 Hz)",
        "utime, sequence, x, y [m],\ntheta [rad], quality, source",
    )
    arrow(
        ax,
        0.5,
        False,
        "MECANUM_WHEEL_STATUS\nwheel_status_t (100 Hz)",
        "utime, sequence, position_rad[4],\n"
        "velocity_radps[4], applied_torque_Nm[4], status",
    )
    ax.text(
        4.0,
        2.42,
        "LCM (udpm://239.255.76.67:7667?ttl=0, or memq:// in one process)"
        "   wheels: 1 FL, 2 FR, 3 RL, 4 RR",
        ha="center",
        va="top",
        fontsize=8.5,
        style="italic",
    )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=110, bbox_inches="tight")
    print(OUT)


if __name__ == "__main__":
    main()
