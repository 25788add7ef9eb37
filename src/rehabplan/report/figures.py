"""The paper's result figures (Pei et al. 2011, Fig. 2 and Fig. 3) and the comparison with the
conventional straight-leg raise, as :class:`matplotlib.figure.Figure` objects.

Figures are built on :class:`~matplotlib.figure.Figure` directly (no pyplot state), so they can
be made from any thread and are freed with the last reference.  Angles are shown in degrees and
the cycle is closed: the value at ``t = T`` (equal to that at ``t = 0``) is appended to every
curve, since the evaluation's grid excludes the endpoint.
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from rehabplan.errors import ConfigError
from rehabplan.evaluation.records import Evaluation
from rehabplan.model.leg import LegModel
from rehabplan.program import Program
from rehabplan.settings import Settings
from rehabplan.units import DEG

VASTI = ("vas_med", "vas_int", "vas_lat")
"""The three vasti, summed as "vasti" in the figures."""
SHEAR_LIMIT_GID = "knee_shear_limit"
"""``gid`` of the dashed line drawn at the knee shear limit."""
LEG_GID = "leg"
"""``gid`` of each stick-figure line in :func:`fig3`."""
ARROW_LENGTH_M = 0.3
"""Length on the plot (m) of the largest force and the largest velocity arrow in :func:`fig3`."""
KEY_ROOM_M = 0.15
"""Room on the plot (m) above the drawing of :func:`fig3` for the key arrows."""


def _label(name: str) -> str:
    return name.replace("_", " ")


def _closed(t: np.ndarray, period: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Time (s) and values with the periodic endpoint ``t = T`` appended."""
    return np.append(t, period), np.concatenate([y, y[:1]], axis=0)


def exercised_joints(evaluation: Evaluation, model: LegModel) -> tuple[int, ...]:
    """DOF indices shown as exercised: the plan's joints, or for an evaluation without a plan
    (the conventional exercise) the DOFs that move during the cycle."""
    if evaluation.plan is not None:
        return tuple(model.dof_names.index(j) for j in evaluation.plan.joints)
    return tuple(int(j) for j in np.flatnonzero(np.ptp(evaluation.q, axis=0) > 0.0))


def vasti_forces(evaluation: Evaluation, model: LegModel) -> np.ndarray:
    """(N, 3) forces of vastus medialis, intermedius and lateralis (N)."""
    return evaluation.muscle_forces[:, [model.muscle_names.index(n) for n in VASTI]]


def rectus_femoris_force(evaluation: Evaluation, model: LegModel) -> np.ndarray:
    """(N,) force of rectus femoris (N)."""
    return evaluation.muscle_forces[:, model.muscle_names.index("rect_fem")]


def _time_axis(ax: Axes, period: float) -> None:
    ax.set_xlim(0.0, period)
    ax.grid(alpha=0.3)


def fig2(evaluation: Evaluation, model: LegModel, settings: Settings) -> Figure:
    """The paper's Fig. 2: one cycle of the exercise in six panels.

    (a) exercised joint angles (deg), (b) angular velocities (deg/s), (c) angular accelerations
    (deg/s²), (d) the robot's force at the foot, pelvis-frame components and magnitude (N),
    (e) the knee shear magnitude with the limit ``settings.limits.knee_shear_N`` as a dashed
    line (N), (f) rectus femoris and vasti forces, the vasti summed and each (N).

    Parameters
    ----------
    evaluation : Evaluation
        The evaluated exercise (designed or conventional).
    model : LegModel
        The model it was evaluated with (DOF and actuator names).
    settings : Settings
        The design settings (the shear limit).

    Returns
    -------
    matplotlib.figure.Figure
    """
    period = float(evaluation.cycle.period)
    t = evaluation.time_s
    joints = exercised_joints(evaluation, model)
    fig = Figure(figsize=(12.0, 10.0), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True).ravel()
    fig.suptitle(f"{evaluation.name} exercise: one cycle, T = {period:.3g} s")

    motion = (
        (evaluation.q, "angle (deg)", "(a) joint angles"),
        (evaluation.qd, "angular velocity (deg/s)", "(b) angular velocities"),
        (evaluation.qdd, "angular acceleration (deg/s²)", "(c) angular accelerations"),
    )
    for ax, (values, ylabel, title) in zip(axes[:3], motion):
        for j in joints:
            ax.plot(*_closed(t, period, values[:, j] / DEG), label=_label(model.dof_names[j]))
        ax.set(ylabel=ylabel, title=title)

    ax = axes[3]
    for k, axis in enumerate("xyz"):
        ax.plot(*_closed(t, period, evaluation.f_ext[:, k]), label=f"$F_{axis}$")
    ax.plot(
        *_closed(t, period, np.linalg.norm(evaluation.f_ext, axis=1)), color="black", label="$|F|$"
    )
    ax.set(ylabel="force (N)", title="(d) robot force at the foot (pelvis frame)")

    ax = axes[4]
    limit = settings.limits.knee_shear_N
    ax.plot(
        *_closed(t, period, evaluation.knee.shear_magnitude_N),
        color="tab:red",
        label="shear $|F_τ|$",
    )
    ax.axhline(
        limit, color="black", linestyle="--", gid=SHEAR_LIMIT_GID, label=f"limit {limit:g} N"
    )
    ax.set(ylabel="shear force (N)", title="(e) tibiofemoral shear")
    ax.set_ylim(bottom=0.0)

    ax = axes[5]
    vasti = vasti_forces(evaluation, model)
    ax.plot(
        *_closed(t, period, rectus_femoris_force(evaluation, model)),
        linewidth=2.0,
        label="rectus femoris",
    )
    ax.plot(*_closed(t, period, vasti.sum(axis=1)), linewidth=2.0, label="vasti (sum)")
    for k, name in enumerate(VASTI):
        ax.plot(*_closed(t, period, vasti[:, k]), linewidth=0.9, linestyle=":", label=_label(name))
    ax.set(ylabel="muscle force (N)", title="(f) quadriceps forces")

    ax.set_ylim(bottom=0.0)

    for ax in axes:
        _time_axis(ax, period)
        ax.legend(fontsize="small")
    for ax in axes[-2:]:
        ax.set_xlabel("time (s)")
    return fig


def _nice(value: float) -> float:
    """The largest 1, 2 or 5 × 10ⁿ not above ``value`` (> 0)."""
    power = 10.0 ** math.floor(math.log10(value))
    return max(m * power for m in (1.0, 2.0, 5.0) if m * power <= value * (1.0 + 1e-12))


def _instants(mask: np.ndarray, count: int) -> np.ndarray:
    """Up to ``count`` evenly spaced sample indices among those where ``mask`` holds."""
    where = np.flatnonzero(mask)
    picks = np.linspace(0, where.size - 1, min(count, where.size)).round().astype(int)
    return where[np.unique(picks)]


def fig3(evaluation: Evaluation, model: LegModel, instants: int = 7) -> Figure:
    """The paper's Fig. 3: stick figures of the leg with the foot's velocity and the robot's force.

    The leg is drawn in the pelvis's sagittal plane (horizontal: y, superior; vertical: x,
    anterior, which points up for a supine patient) as hip → knee (the moving tibia origin) →
    ankle → foot point, at ``instants`` evenly spaced samples of flexion (section 1,
    0 ≤ t ≤ t1) and of extension (t > t1), where t1 is the turning time of the first exercised
    joint.  At the foot point, the sagittal components of the robot's force (N) and of the
    foot's velocity ``J(q)·qd`` (m/s) are drawn as arrows, each with one scale for both panels
    and a key arrow giving it.

    Parameters
    ----------
    evaluation : Evaluation
        The evaluated exercise.
    model : LegModel
        The model it was evaluated with.
    instants : int
        Instants drawn in each phase (at most the samples in that phase).

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ConfigError
        If ``instants`` is not positive.
    """
    if instants < 1:
        raise ConfigError(
            f"instants: expected a positive number of instants per phase, got {instants}"
        )
    t = evaluation.time_s
    t1 = float(evaluation.cycle.t1[0])
    phases = (
        (_instants(t <= t1, instants), f"(a) flexion, 0 ≤ t ≤ {t1:.3g} s"),
        (
            _instants(t > t1, instants),
            f"(b) extension, {t1:.3g} < t < {float(evaluation.cycle.period):.3g} s",
        ),
    )
    origins = model.pose(evaluation.q).origin
    foot = evaluation.foot_point
    velocity = np.einsum("nij,nj->ni", model.foot_jacobian(evaluation.q), evaluation.qd)
    drawn = np.concatenate([idx for idx, _ in phases])
    force_max = float(np.linalg.norm(evaluation.f_ext[drawn, :2], axis=1).max()) or 1.0
    speed_max = float(np.linalg.norm(velocity[drawn, :2], axis=1).max()) or 1.0
    # quiver: arrow length on the plot = value / scale (plot units are metres)
    force_scale, speed_scale = force_max / ARROW_LENGTH_M, speed_max / ARROW_LENGTH_M

    # bounds of every drawn point and arrow tip, with headroom above for the key arrows
    tips = [
        foot[drawn, :2] + evaluation.f_ext[drawn, :2] / force_scale,
        foot[drawn, :2] + velocity[drawn, :2] / speed_scale,
    ]
    points = np.vstack([origins[drawn, :, :2].reshape(-1, 2), foot[drawn, :2], *tips])
    low, high = points.min(axis=0) - KEY_ROOM_M / 3.0, points.max(axis=0) + KEY_ROOM_M / 3.0
    high[0] += KEY_ROOM_M

    fig = Figure(figsize=(12.0, 6.0), layout="constrained")
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    fig.suptitle(
        f"{evaluation.name} exercise: leg, robot force and foot velocity (sagittal plane; dark = early, light = late)"
    )
    for ax, (idx, title) in zip(axes, phases):
        for i, colour in zip(idx, colormaps["viridis"](np.linspace(0.0, 0.85, idx.size))):
            chain = np.vstack([origins[i], foot[i]])
            ax.plot(
                chain[:, 1],
                chain[:, 0],
                "-o",
                color=colour,
                markersize=3.0,
                linewidth=1.5,
                gid=LEG_GID,
            )
        force = ax.quiver(
            foot[idx, 1],
            foot[idx, 0],
            evaluation.f_ext[idx, 1],
            evaluation.f_ext[idx, 0],
            color="tab:red",
            angles="xy",
            scale_units="xy",
            scale=force_scale,
            width=0.004,
        )
        speed = ax.quiver(
            foot[idx, 1],
            foot[idx, 0],
            velocity[idx, 1],
            velocity[idx, 0],
            color="tab:blue",
            angles="xy",
            scale_units="xy",
            scale=speed_scale,
            width=0.004,
        )
        ax.quiverkey(
            force,
            0.72,
            0.96,
            _nice(force_max),
            f"force {_nice(force_max):g} N",
            labelpos="E",
            coordinates="axes",
        )
        ax.quiverkey(
            speed,
            0.72,
            0.91,
            _nice(speed_max),
            f"velocity {_nice(speed_max):g} m/s",
            labelpos="E",
            coordinates="axes",
        )
        ax.set(
            title=title,
            xlabel="y, superior (m)",
            ylabel="x, anterior = up (m)",
            aspect="equal",
            xlim=(low[1], high[1]),
            ylim=(low[0], high[0]),
        )
        ax.grid(alpha=0.3)
    return fig


def comparison_figure(program: Program) -> Figure:
    """Designed vs conventional exercise.

    (a) energy efficiency η, (b) peak knee shear with the limit as a dashed line (N), and the
    forces of (c) rectus femoris and (d) the vasti (summed) over the normalised cycle, 0–100 %
    (N).

    Parameters
    ----------
    program : Program
        The designed program with its conventional comparison.

    Returns
    -------
    matplotlib.figure.Figure
    """
    table = program.comparison()
    runs = (
        ("designed", program.designed, "tab:blue"),
        ("conventional", program.conventional, "tab:orange"),
    )
    names = [name for name, _, _ in runs]
    colours = [colour for _, _, colour in runs]
    fig = Figure(figsize=(12.0, 8.0), layout="constrained")
    (eta_ax, shear_ax), (rf_ax, vasti_ax) = fig.subplots(2, 2)
    fig.suptitle("designed exercise vs conventional straight-leg raise")

    bars = eta_ax.bar(names, [table[n]["eta"] for n in names], color=colours)
    eta_ax.bar_label(bars, fmt="%.3g")
    eta_ax.set(title=r"(a) energy efficiency $\eta = E_m / E_\tau$", ylabel=r"$\eta$ (–)")
    eta_ax.margins(y=0.12)

    bars = shear_ax.bar(names, [table[n]["peak_knee_shear_N"] for n in names], color=colours)
    shear_ax.bar_label(bars, fmt="%.3g")
    limit = program.settings.limits.knee_shear_N
    shear_ax.axhline(
        limit, color="black", linestyle="--", gid=SHEAR_LIMIT_GID, label=f"limit {limit:g} N"
    )
    shear_ax.set(title="(b) peak tibiofemoral shear", ylabel="shear force (N)")
    shear_ax.margins(y=0.12)
    shear_ax.legend(fontsize="small")

    for name, evaluation, colour in runs:
        period = float(evaluation.cycle.period)
        t, rf = _closed(evaluation.time_s, period, rectus_femoris_force(evaluation, program.model))
        _, vasti = _closed(
            evaluation.time_s, period, vasti_forces(evaluation, program.model).sum(axis=1)
        )
        rf_ax.plot(100.0 * t / period, rf, color=colour, label=f"{name} (T = {period:.3g} s)")
        vasti_ax.plot(100.0 * t / period, vasti, color=colour, label=f"{name} (T = {period:.3g} s)")
    for ax, title in ((rf_ax, "(c) rectus femoris"), (vasti_ax, "(d) vasti (sum)")):
        ax.set(title=title, xlabel="cycle (%)", ylabel="muscle force (N)", xlim=(0.0, 100.0))
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    return fig
