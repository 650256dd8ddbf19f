"""Plot functions: each draws on the matplotlib Axes it is given (or a
sequence of them, one per panel) and returns it; the caller decides the
figure and the file (`diagrams.viz.figures` for the report's figures,
notebooks for their own layouts).

Nothing here uses pyplot state, so the module works under any backend,
headless included, and does not change the backend of a notebook that
imports it.
"""

import numpy as np
from matplotlib import patheffects
from matplotlib.patches import Patch

from systems.control.navigation_function import NavigationFunction
from systems.model.parameters import WHEEL_NAMES

WHEEL_LABELS = [
    f"wheel {i + 1} ({name.replace('_', '-')})" for i, name in enumerate(WHEEL_NAMES)
]


def _spans(mask):
    """(first, last) index pairs of the runs of True in a boolean array."""
    edges = np.flatnonzero(np.diff(mask.astype(int)))
    starts = list(edges[~mask[edges]] + 1)
    ends = list(edges[mask[edges]])
    if mask.size and mask[0]:
        starts.insert(0, 0)
    if mask.size and mask[-1]:
        ends.append(len(mask) - 1)
    return list(zip(starts, ends))


#: How the slip intervals are shaded (`shade_slip`, `slip_legend_handle`).
_SLIP_STYLE = {"color": "tab:red", "alpha": 0.15, "lw": 0}
_SLIP_LABEL = "a wheel slips (shaded)"


def shade_slip(ax, time, modes):
    """Shades the intervals where any wheel of `modes` (n, wheels) slips
    (a sample's mode holds until the next sample)."""
    slipping = np.any(modes != 0, axis=1)
    for a, b in _spans(slipping):
        ax.axvspan(time[a], time[min(b + 1, len(time) - 1)], **_SLIP_STYLE)
    return ax


def slip_legend_handle() -> Patch:
    """The legend entry of `shade_slip`'s shading (present whether or not
    anything slipped in the plotted interval)."""
    return Patch(label=_SLIP_LABEL, **_SLIP_STYLE)


def mark_events(ax, fault_time=None, goal_time=None, isolation_time=None):
    """Vertical lines, each labelled with its time: the fault instant (red,
    dashed), the isolation of the fault (purple, dotted) and the time to
    goal (black, dash-dot); None leaves a line out."""
    if fault_time is not None:
        ax.axvline(
            fault_time,
            color="tab:red",
            ls="--",
            lw=1,
            label=f"fault ({fault_time:g} s)",
        )
    if isolation_time is not None:
        ax.axvline(
            isolation_time,
            color="tab:purple",
            ls=":",
            lw=1.6,
            label=f"isolated ({isolation_time:.2f} s)",
        )
    if goal_time is not None:
        ax.axvline(
            goal_time,
            color="k",
            ls="-.",
            lw=1.2,
            label=f"goal reached ({goal_time:.2f} s)",
        )
    return ax


def merged_legend(ax, axes=None, extra=(), **kwargs):
    """One legend on `ax` with the labelled artists of every Axes in `axes`
    (default: `ax` alone), each label once, then the `extra` handles."""
    handles, labels = [], []
    for a in [ax] if axes is None else axes:
        for h, l in zip(*a.get_legend_handles_labels()):
            if l not in labels:
                handles.append(h)
                labels.append(l)
    for h in extra:
        if h.get_label() not in labels:
            handles.append(h)
            labels.append(h.get_label())
    return ax.legend(handles, labels, **kwargs)


def plot_wheel_force(
    ax,
    time,
    forces,
    friction_limit_N,
    modes,
    ylabel="force [N]",
    *,
    fault_time=None,
    goal_time=None,
):
    """One wheel: f_e along its roller axis and |F| against the Coulomb
    bound +-mu_s F_N, its slip intervals shaded (`forces` (n, 2): f_e, f_n;
    `modes` (n,)), the fault instant and the time to goal marked."""
    ax.plot(time, forces[:, 0], lw=1, label="$f_e$ (roller axis)")
    ax.plot(time, np.hypot(forces[:, 0], forces[:, 1]), lw=1, ls="--", label="$|F|$")
    for sign in (1, -1):
        ax.axhline(
            sign * friction_limit_N,
            color="k",
            lw=0.8,
            ls=":",
            label=(
                rf"friction limit $\pm\mu_s F_N$ = $\pm${friction_limit_N:.1f} N"
                if sign > 0
                else None
            ),
        )
    shade_slip(ax, time, np.reshape(modes, (-1, 1)))
    mark_events(ax, fault_time, goal_time)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.grid(alpha=0.3)
    return ax


def plot_friction(
    axes,
    time,
    contact_forces,
    friction_limit_N,
    modes,
    *,
    fault_time=None,
    goal_time=None,
):
    """`plot_wheel_force` for each wheel, one Axes each (thesis 5-6); one
    legend above the first panel."""
    for i, ax in enumerate(axes):
        plot_wheel_force(
            ax,
            time,
            contact_forces[:, 2 * i : 2 * i + 2],
            friction_limit_N,
            modes[:, i],
            f"{WHEEL_LABELS[i]}\nforce [N]",
            fault_time=fault_time,
            goal_time=goal_time,
        )
    merged_legend(
        axes[0],
        axes,
        [slip_legend_handle()],
        loc="lower right",
        bbox_to_anchor=(1.0, 1.0),
        fontsize=8,
        ncol=3,
        frameon=False,
        borderaxespad=0.2,
    )
    axes[-1].set_xlabel("time [s]")
    return axes


def plot_friction_use(
    ax,
    time,
    contact_forces,
    friction_limit_N,
    modes,
    *,
    fault_time=None,
    goal_time=None,
):
    """All wheels on one Axes: |F_i| / (mu_s F_N), the share of the friction
    limit each contact force uses (1: the wheel is about to slip), the slip
    intervals shaded, the fault instant and the time to goal marked."""
    for i in range(4):
        f = contact_forces[:, 2 * i : 2 * i + 2]
        ax.plot(
            time,
            np.hypot(f[:, 0], f[:, 1]) / friction_limit_N,
            lw=1,
            label=f"wheel {i + 1}",
        )
    ax.axhline(1.0, color="k", ls=":", lw=0.8, label=r"friction limit $\mu_s F_N$")
    shade_slip(ax, time, modes)
    mark_events(ax, fault_time, goal_time)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$|F_i| / \mu_s F_N$")
    ax.grid(alpha=0.3)
    return ax


def plot_wheel_modes(
    ax,
    time,
    modes,
    title="Wheel modes (witness-triggered switches)",
    *,
    fault_time=None,
    goal_time=None,
):
    """Each wheel's mode (slip-, roll, slip+) over time, one band a wheel,
    the fault instant and the time to goal marked."""
    for i in range(modes.shape[1]):
        ax.step(time, modes[:, i] + 3 * (3 - i), where="post", lw=1.2)
    ax.set_yticks([3 * (3 - i) + m for i in range(4) for m in (-1, 0, 1)])
    ax.set_yticklabels(
        [f"w{i + 1} {name}" for i in range(4) for name in ("slip-", "roll", "slip+")],
        fontsize=7,
    )
    mark_events(ax, fault_time, goal_time)
    ax.set_xlabel("time [s]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="upper right")
    return ax


def plot_signals(
    ax,
    time,
    values,
    labels,
    ylabel,
    title=None,
    fault_time=None,
    bounds=None,
    legend: bool = True,
    *,
    bounds_label=None,
    goal_time=None,
):
    """A time plot of the columns of `values`, with horizontal `bounds`
    (one legend entry, `bounds_label`), the fault instant and the time to
    goal (thesis 5-4, 5-5, 5-8, 5-9)."""
    for k, label in enumerate(labels):
        ax.plot(time, values[:, k], lw=1, label=label)
    for j, b in enumerate(bounds or ()):
        ax.axhline(b, color="k", ls=":", lw=0.8, label=bounds_label if j == 0 else None)
    mark_events(ax, fault_time, goal_time)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    if legend:
        n = len(ax.get_legend_handles_labels()[0])
        ax.legend(fontsize=8, ncol=min(n, 4), loc="upper right")
    return ax


def plot_motion(axes, time, signals, *, torque_limit_Nm=None):
    """Four panels: body velocities, wheel speeds, torques (against
    +-`torque_limit_Nm`) and slip velocities of a plant run, slip intervals
    shaded."""
    v = signals["body_velocity"]
    for k, label in enumerate(["$u_x$ [m/s]", "$u_y$ [m/s]", r"$\omega$ [rad/s]"]):
        axes[0].plot(time, v[:, k], label=label)
    axes[0].set_ylabel("body velocity")
    for i in range(4):
        axes[1].plot(time, signals["wheel_speeds"][:, i], lw=1, label=WHEEL_LABELS[i])
        axes[2].plot(time, signals["applied_torque"][:, i], lw=1)
        axes[3].plot(time, signals["slip_velocities"][:, i], lw=1)
    if torque_limit_Nm is not None:
        for sign in (1, -1):
            axes[2].axhline(
                sign * torque_limit_Nm,
                color="k",
                ls=":",
                lw=0.8,
                label=(
                    rf"torque limit $\pm${torque_limit_Nm:g} N m" if sign > 0 else None
                ),
            )
        axes[2].legend(loc="upper right", fontsize=8)
    axes[1].set_ylabel("wheel speed [rad/s]")
    axes[2].set_ylabel("torque [N m]")
    axes[3].set_ylabel("slip velocity $s_i$ [m/s]")
    for ax in axes:
        shade_slip(ax, time, signals["wheel_modes"])
        ax.grid(alpha=0.3)
    merged_legend(
        axes[0], extra=[slip_legend_handle()], loc="upper right", fontsize=8, ncol=4
    )
    axes[1].legend(loc="upper right", fontsize=8, ncol=2)
    axes[-1].set_xlabel("time [s]")
    return axes


def plot_path(ax, pose, modes, title="Path in the world frame"):
    """The path in the world frame, the samples where a wheel slips marked."""
    ax.plot(pose[:, 0], pose[:, 1], lw=1.2, label="path")
    slipping = np.any(modes != 0, axis=1)
    ax.plot(
        pose[slipping, 0],
        pose[slipping, 1],
        ".",
        ms=2,
        color="tab:red",
        label="a wheel slips",
    )
    ax.plot(*pose[0, :2], "go", label="start")
    ax.plot(*pose[-1, :2], "ks", label="end")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return ax


def plot_workspace(
    ax,
    nf: NavigationFunction,
    path_xy=None,
    start=None,
    fault_xy=None,
    title="Workspace and path",
    *,
    grid: int = 161,
    filled: bool = True,
    log_form: bool = False,
):
    """Workspace wall, obstacles, the navigation function's level sets at
    the goal heading on a `grid` x `grid` raster (`filled`, with a colour
    bar, or lines), goal, start, path and the fault instant (thesis figures
    5-2, 5-3, 5-7, 5-16, 5-20). `log_form`: the level sets of
    psi = k ln(gamma) - ln(beta) instead (the same critical points; phi is
    a plateau near 1 for a large k), at its 5-95 % quantiles."""
    ws, goal = nf.workspace, nf.goal
    xs = np.linspace(ws.center[0] - ws.radius, ws.center[0] + ws.radius, grid)
    ys = np.linspace(ws.center[1] - ws.radius, ws.center[1] + ws.radius, grid)
    phi = np.full((grid, grid), np.nan)
    for a, y in enumerate(ys):
        for b, x in enumerate(xs):
            if nf.is_free((x, y, goal[2])):
                q = (x, y, goal[2])
                phi[a, b] = nf.psi(q) if log_form else nf.value(q)
    if log_form:
        finite = phi[np.isfinite(phi)]
        levels = np.unique(np.quantile(finite, np.linspace(0.05, 0.95, 21)))
        phi = np.clip(phi, levels[0], levels[-1])
        if filled:
            contour = ax.contourf(xs, ys, phi, levels=levels, cmap="viridis", alpha=0.8)
            ax.figure.colorbar(
                contour,
                ax=ax,
                shrink=0.8,
                label=rf"$\psi = k \ln\gamma - \ln\beta$, k = {nf.k:g} (heading at goal)",
            )
        else:
            ax.contour(xs, ys, phi, levels=levels, linewidths=0.6, cmap="viridis")
    elif filled:
        contour = ax.contourf(
            xs, ys, phi, levels=np.linspace(0, 1, 21), cmap="viridis", alpha=0.8
        )
        ax.figure.colorbar(
            contour, ax=ax, shrink=0.8, label=r"$\varphi$ (heading at goal)"
        )
    else:
        ax.contour(xs, ys, phi, levels=12, linewidths=0.6, cmap="viridis")
    t = np.linspace(0, 2 * np.pi, 200)
    ax.plot(
        ws.center[0] + ws.radius * np.cos(t),
        ws.center[1] + ws.radius * np.sin(t),
        "k",
        lw=2,
    )
    for j, o in enumerate(ws.obstacles):
        ax.fill(
            o.center[0] + o.radius * np.cos(t),
            o.center[1] + o.radius * np.sin(t),
            color="tab:red",
            label="obstacle" if j == 0 else None,
        )
    if filled:
        # The raster leaves unfilled (white) where phi is undefined: the
        # robot's disc would touch an obstacle or the wall.
        ax.fill(
            [],
            [],
            facecolor="white",
            edgecolor="0.5",
            lw=0.8,
            label=f"no room for the robot (radius {nf.robot_radius:g} m)",
        )
    if path_xy is not None:
        ax.plot(
            path_xy[:, 0],
            path_xy[:, 1],
            color="white" if filled else "tab:blue",
            lw=2,
            label="path",
            # A dark outline: visible on the white no-room region and in
            # the legend's white box.
            path_effects=[
                patheffects.Stroke(linewidth=3.5, foreground="0.15"),
                patheffects.Normal(),
            ]
            if filled
            else None,
        )
    poses = [(goal, "tab:green")]
    if start is not None:
        ax.plot(*start[:2], "o", color="tab:orange", ms=9, label="start")
        poses.insert(0, (start, "tab:orange"))
    ax.plot(*goal[:2], "*", color="tab:green", ms=14, label="goal")
    for q, color in poses:
        ax.arrow(
            q[0],
            q[1],
            0.25 * np.cos(q[2]),
            0.25 * np.sin(q[2]),
            width=0.01,
            color=color,
        )
    if fault_xy is not None:
        ax.plot(*fault_xy, "X", color="tab:red", ms=12, label="fault")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    return ax


def plot_fault_state(ax, time, fault_state, fault_time=None, title=None):
    """The fault state (1 per wheel believed faulty) over time, one band a
    wheel, and the instant the fault was injected."""
    for i in range(fault_state.shape[1]):
        ax.step(time, fault_state[:, i] + 1.2 * i, where="post", label=f"wheel {i + 1}")
    if fault_time is not None:
        ax.axvline(fault_time, color="tab:red", ls="--", lw=1, label="fault injected")
    ax.set_yticks([1.2 * i + 0.5 for i in range(fault_state.shape[1])])
    ax.set_yticklabels([f"wheel {i + 1}" for i in range(fault_state.shape[1])])
    ax.set_xlabel("time [s]")
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    return ax


def plot_diagnosis(
    ax,
    time,
    true_state,
    believed_state,
    *,
    inconclusive=None,
    fault_time=None,
    isolation_time=None,
    goal_time=None,
    title=None,
):
    """True against believed fault state, one band a wheel (wheel 1 on
    top): red where the wheel has failed (the truth), a black step where
    the diagnosis holds it faulty (`believed_state`, the fault_state the
    controller receives; `true_state` and it are (n, 4) of 0/1). Hatched:
    the samples where the diagnosis is inconclusive (`inconclusive` (n,)
    bool), where a low black line means "nothing isolated", not "healthy".
    The fault, the isolation and the time to goal are marked."""
    n_wheels = true_state.shape[1]
    offsets = [1.5 * (n_wheels - 1 - i) for i in range(n_wheels)]
    for i, off in enumerate(offsets):
        ax.fill_between(
            time,
            off,
            off + true_state[:, i],
            step="post",
            color="tab:red",
            alpha=0.35,
            lw=0,
            label="failed (truth)" if i == 0 else None,
        )
        ax.step(
            time,
            off + believed_state[:, i],
            where="post",
            color="k",
            lw=1.6,
            label="believed faulty (fault_state)" if i == 0 else None,
        )
    if inconclusive is not None:
        for k, (a, b) in enumerate(_spans(np.asarray(inconclusive, dtype=bool))):
            ax.axvspan(
                time[a],
                time[min(b + 1, len(time) - 1)],
                facecolor="none",
                edgecolor="0.6",
                hatch="///",
                lw=0,
                label="inconclusive" if k == 0 else None,
            )
    mark_events(ax, fault_time, goal_time, isolation_time)
    ax.set_yticks([off + 0.5 for off in offsets])
    ax.set_yticklabels(WHEEL_LABELS[:n_wheels], fontsize=8)
    ax.set_ylim(-0.25, offsets[0] + 1.25)
    ax.set_xlabel("time [s]")
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3, axis="x")
    return ax


def hypothesis_leads(log_likelihoods: np.ndarray) -> np.ndarray:
    """(n, h): each hypothesis's log-likelihood minus the best of the
    others, L_h - max_{g != h} L_g; positive for the leader only."""
    L = np.asarray(log_likelihoods, dtype=float)
    order = np.argsort(L, axis=1)
    rows = np.arange(len(L))
    best = L[rows, order[:, -1]]
    second = L[rows, order[:, -2]]
    leads = L - best[:, None]
    leads[rows, order[:, -1]] = best - second
    return leads


def plot_hypothesis_leads(
    ax,
    time,
    log_likelihoods,
    hypothesis_names,
    decision_margin,
    ambiguity_margin=None,
    *,
    true_name=None,
    fault_time=None,
    isolation_time=None,
    goal_time=None,
):
    """The hypothesis bank's evidence: each hypothesis's lead over its best
    rival (`hypothesis_leads`). The bank isolates once the leader's lead
    reaches `decision_margin`; the hypotheses within `ambiguity_margin` of
    the leader are its candidates. Hypotheses that lead at some time are
    drawn in colour (`true_name`, the true one, thicker), the others
    grey; leads below -3 decision margins are clipped, the axis is
    logarithmic beyond +-`decision_margin`. A log-likelihood of -inf (a
    conclusion that no hypothesis reaches) never leads; a leader without a
    finite rival is drawn at the top of the axis."""
    leads = hypothesis_leads(log_likelihoods)
    floor = -3.0 * decision_margin
    finite = leads[np.isfinite(leads)]
    top = max(2.0 * decision_margin, 1.5 * finite.max() if finite.size else 0.0)
    shown = np.clip(leads, floor, top)
    others = False
    for h, name in enumerate(hypothesis_names):
        if np.any(leads[:, h] > 0):
            ax.plot(
                time,
                shown[:, h],
                lw=2.0 if name == true_name else 1.2,
                label=f"{name}" + (" (true)" if name == true_name else ""),
            )
        else:
            ax.plot(
                time,
                shown[:, h],
                color="0.6",
                lw=0.7,
                label=None if others else "other hypotheses",
            )
            others = True
    ax.axhline(
        decision_margin,
        color="k",
        ls=":",
        lw=0.9,
        label=f"decision margin ({decision_margin:g})",
    )
    if ambiguity_margin is not None:
        ax.axhline(
            -ambiguity_margin,
            color="0.3",
            ls="--",
            lw=0.8,
            label=f"ambiguity margin (-{ambiguity_margin:g})",
        )
    mark_events(ax, fault_time, goal_time, isolation_time)
    # Linear up to the decision margin, logarithmic beyond: the crossing of
    # the margin stays readable next to leads of thousands.
    ax.set_yscale("symlog", linthresh=decision_margin)
    ax.set_ylim(floor * 1.05, top * 1.05)
    ax.set_ylabel("lead over best rival\n(log-likelihood, symlog)", fontsize=8)
    ax.grid(alpha=0.3)
    return ax


def plot_camera_errors(
    axes, errors, period_s, fault_time=None, rms=None, *, goal_time=None
):
    """Two panels: position error [mm] and heading error [deg] of each
    camera image against the true pose at its time stamp (`errors` of
    `diagrams.analysis.scenario.camera_estimate_errors`); lost images
    (dropped, occluded, marker not found) shaded and ticked, the fault and
    the time to goal marked. `rms` (position [m], heading [rad]) goes into
    the legend."""
    time, valid, error = errors["time"], errors["valid"], errors["error"]
    mm = 1000.0 * error[:, :2]
    axes[0].plot(
        time,
        np.hypot(mm[:, 0], mm[:, 1]),
        ".-",
        lw=1,
        ms=3,
        color="k",
        label="|error|" + (f" (RMS {1000 * rms[0]:.2f} mm)" if rms else ""),
    )
    axes[0].plot(time, mm[:, 0], lw=0.8, alpha=0.7, label="x")
    axes[0].plot(time, mm[:, 1], lw=0.8, alpha=0.7, label="y")
    axes[0].set_ylabel("position error [mm]")
    axes[1].plot(
        time,
        np.degrees(error[:, 2]),
        ".-",
        lw=1,
        ms=3,
        color="tab:purple",
        label="heading" + (f" (RMS {np.degrees(rms[1]):.3f} deg)" if rms else ""),
    )
    axes[1].set_ylabel("heading error [deg]")
    # Each image covers +- half a frame period.
    spans = [
        (time[a] - 0.5 * period_s, time[b] + 0.5 * period_s) for a, b in _spans(~valid)
    ]
    for ax in axes:
        ax.axhline(0.0, color="k", lw=0.6)
        for k, (a, b) in enumerate(spans):
            ax.axvspan(
                a,
                b,
                color="tab:red",
                alpha=0.15,
                lw=0,
                label="lost (dropped, occluded, not found)" if k == 0 else None,
            )
        # A tick per lost image, visible however short the span.
        ax.plot(
            time[~valid],
            np.zeros((~valid).sum()),
            "|",
            color="tab:red",
            ms=8,
            transform=ax.get_xaxis_transform(),
        )
        mark_events(ax, fault_time, goal_time)
        ax.grid(alpha=0.3)
        # Above the panel, off the data.
        ax.legend(
            loc="lower right",
            bbox_to_anchor=(1.0, 1.0),
            fontsize=8,
            ncol=4,
            frameon=False,
            borderaxespad=0.2,
        )
    axes[-1].set_xlabel("image time [s]")
    return axes


def plot_residuals(
    axes,
    time,
    body_residuals,
    motion_index,
    bands=None,
    decision_time=None,
    flags=None,
    titles=None,
):
    """Three panels: the body residuals (x, y [m], heading [deg]), the
    motion boundaries (grey) and, over each motion k, the decision tables'
    zero band (dotted) and sign threshold (dashed) of `bands[k]` (a dict
    with "zero_band" and "sign_threshold", 3 values each, None where a
    residual has no sign threshold: `DiagnosisRun.thresholds` of the
    motion's direction); the decision at `decision_time` (green), the first
    raised detection flag of `flags` (red) (style of thesis figures 3-4,
    3-5, 3-8, 3-9, 3-11)."""
    labels = ["r (x body) [m]", "r (y body) [m]", "r3 heading [deg]"]
    scale = [1.0, 1.0, 180 / np.pi]
    motion = motion_index[:, 0]
    starts = np.flatnonzero(np.diff(motion) != 0) + 1
    for i, ax in enumerate(axes):
        ax.plot(time, body_residuals[:, i] * scale[i], lw=1)
        for k, band in enumerate(bands or ()):
            rows = np.flatnonzero(motion == k)
            if not rows.size:
                continue
            span = (time[rows[0]], time[rows[-1]])
            for key, style, label in (
                ("zero_band", ":", "zero band"),
                ("sign_threshold", "--", "sign threshold"),
            ):
                value = band[key][i]
                if value is None:
                    continue
                for sign in (1, -1):
                    ax.plot(
                        span,
                        [sign * value * scale[i]] * 2,
                        color="k",
                        ls=style,
                        lw=0.8,
                        label=label if sign == 1 else None,
                    )
        if flags is not None:
            raised = np.flatnonzero(flags[:, i] != 0)
            if raised.size:
                ax.axvline(
                    time[raised[0]], color="tab:red", ls="--", lw=1, label="flag raised"
                )
        for start in starts:
            ax.axvline(time[start], color="tab:gray", lw=0.8)
        if decision_time is not None:
            ax.axvline(
                decision_time, color="tab:green", ls="--", lw=1, label="decision"
            )
        ax.set_ylabel(labels[i], fontsize=8)
        if titles is not None:
            ax.set_title(titles[i], fontsize=10)
        ax.grid(alpha=0.3)
    if any(ax.get_legend_handles_labels()[0] for ax in axes):
        # Above the panels, or inside the first one when they have titles.
        where = (
            {"loc": "best"}
            if titles is not None
            else {
                "loc": "lower right",
                "bbox_to_anchor": (1.0, 1.0),
                "ncol": 4,
                "frameon": False,
                "borderaxespad": 0.2,
            }
        )
        merged_legend(axes[0], axes, fontsize=7, **where)
    return axes


def plot_diagnosis_robustness(axes, results):
    """The diagnosis away from its tuning point (`diagrams.robustness`'s
    results: {case: {strategy: summary}}), one bar per case and strategy on
    three Axes: the share of faulty runs isolated correctly (with the
    shares reported healthy and inconclusive stacked on top, in red and
    grey), the false-alarm rate of the fault-free runs, and the p95
    detection delay (hatched) and isolation time."""
    cases = list(results)
    strategies = sorted({s for summaries in results.values() for s in summaries})
    width = 0.8 / len(strategies)
    x = np.arange(len(cases))
    for k, strategy in enumerate(strategies):
        offset = x + (k - (len(strategies) - 1) / 2) * width
        rows = [results[c].get(strategy) for c in cases]

        def share(key, total, rows=rows):
            return np.array([r[key] / r[total] if r else np.nan for r in rows])

        correct = share("faulty_runs_correct", "faulty_runs")
        healthy = share("faulty_runs_reported_healthy", "faulty_runs")
        inconclusive = np.array(
            [
                r["inconclusive"] / (r["runs"] + r["fault_free_runs"]) if r else np.nan
                for r in rows
            ]
        )
        bars = axes[0].bar(offset, correct, width, label=strategy)
        colour = bars.patches[0].get_facecolor()
        axes[0].bar(offset, healthy, width, bottom=correct, color="tab:red")
        axes[0].bar(offset, inconclusive, width, bottom=correct + healthy, color="0.6")
        axes[1].bar(
            offset, share("false_alarms", "fault_free_runs"), width, color=colour
        )
        for key, hatch in (
            ("isolation_time_p95_s", None),
            ("detection_delay_p95_s", "//"),
        ):
            values = [r[key] if r and r[key] is not None else np.nan for r in rows]
            axes[2].bar(
                offset,
                values,
                width,
                color=colour,
                hatch=hatch,
                edgecolor="k" if hatch else None,
                alpha=0.5 if hatch else 1.0,
            )
    axes[0].set_ylabel("faulty runs isolated")
    axes[0].set_ylim(0, 1.05)
    axes[1].set_ylabel("false-alarm rate")
    axes[1].set_ylim(0, max(0.05, axes[1].get_ylim()[1]))
    axes[2].set_ylabel("p95 isolation / detection (hatched) [s]")
    axes[0].legend(loc="lower left", fontsize=8)
    for ax in axes:
        ax.set_xticks(x, cases, rotation=30, ha="right", fontsize=8)
        ax.grid(alpha=0.3, axis="y")
    return axes
