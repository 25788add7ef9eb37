"""A simulated run's files: the log CSV and its figure, written all-or-nothing.

The CSV has one row per control step: ``time_s``, ``state`` (tracking, correcting, safe_stop,
holding), then per exercised joint the program's angle (``<dof>_planned_rad``), the simulated
leg's (``<dof>_actual_rad``), the commanded (``<dof>_command_rad``) and the corrector's
estimate (``<dof>_estimate_rad``); the commanded added force, the force sensor's reading and
the force the robot applied (impedance included), pelvis frame (``force_command_x_N`` …,
``force_measured_x_N`` …, ``force_applied_x_N`` …); the foot plate's moment on the foot,
right-leg frame (``plate_moment_x_N_m`` …); and the model-predicted ‖knee shear‖ the
corrector certified for its command (``knee_shear_command_N``: empty while stopping and
holding, the relaxed hold's while lowering) and that of the simulated leg from every load it
receives (``knee_shear_actual_N``, empty where the model cannot balance it); and how far the
program runs behind its clock after a rejoin at a nearby phase (``program_delay_s``).  Numbers
have 9 significant digits.

The figure is built on :class:`matplotlib.figure.Figure` directly (no pyplot state), as the
report's figures are.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rehabplan.io.files import atomic_directory
from rehabplan.online.patient_sim import SimulationLog
from rehabplan.online.records import State
from rehabplan.units import DEG

SHADES = {
    State.CORRECTING: "#fde9b8",
    State.PAUSED: "#e4d7f2",
    State.SAFE_STOP: "#f7c6c6",
    State.HOLDING: "#dcdcdc",
    State.LOWERING: "#cfe3f5",
}
"""Background of the figure's spans in each state other than tracking."""


def log_columns(log: SimulationLog) -> dict[str, np.ndarray | list[str]]:
    """The CSV's columns, in order (see the module docstring)."""
    columns: dict[str, np.ndarray | list[str]] = {
        "time_s": log.time_s,
        "state": [s.value for s in log.state],
    }
    for label, values in (
        ("planned", log.q_planned),
        ("actual", log.q_actual),
        ("command", log.q_command),
        ("estimate", log.q_estimate),
    ):
        for j, dof in enumerate(log.joints):
            columns[f"{dof}_{label}_rad"] = values[:, j]
    for label, values in (
        ("command", log.force_command_N),
        ("measured", log.force_measured_N),
        ("applied", log.force_applied_N),
    ):
        for k, axis in enumerate("xyz"):
            columns[f"force_{label}_{axis}_N"] = values[:, k]
    for k, axis in enumerate("xyz"):
        columns[f"plate_moment_{axis}_N_m"] = log.plate_moment_N_m[:, k]
    columns["knee_shear_command_N"] = log.knee_shear_command_N
    columns["knee_shear_actual_N"] = log.knee_shear_actual_N
    columns["program_delay_s"] = log.program_delay_s
    return columns


def _cell(value: float | str) -> str:
    if isinstance(value, str):
        return value
    return "" if not math.isfinite(value) else f"{value:.9g}"


def write_log_csv(path: Path, log: SimulationLog) -> None:
    """Write the log CSV (NaN as an empty cell)."""
    columns = log_columns(log)
    rows = zip(*(list(c) for c in columns.values()))
    lines = [",".join(columns)] + [
        ",".join(_cell(v if isinstance(v, str) else float(v)) for v in row) for row in rows
    ]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def _spans(log: SimulationLog) -> list[tuple[float, float, State]]:
    """(start, end, state) of each run of steps in one state other than tracking (s)."""
    spans, start = [], 0
    for k in range(1, len(log.state) + 1):
        if k == len(log.state) or log.state[k] is not log.state[start]:
            if log.state[start] is not State.TRACKING:
                spans.append((float(log.time_s[start]), float(log.time_s[k - 1]), log.state[start]))
            start = k
    return spans


def simulation_figure(log: SimulationLog, knee_shear_limit_N: float):
    """Angles, forces and knee shear of a run over time, states shaded.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    fig = Figure(figsize=(9.0, 8.0), layout="constrained")
    angle, force, shear = fig.subplots(3, 1, sharex=True)
    t = log.time_s
    for j, dof in enumerate(log.joints):
        colour = f"C{j}"
        name = dof.replace("_", " ")
        angle.plot(
            t, log.q_planned[:, j] / DEG, "--", color=colour, lw=1.0, label=f"{name}: program"
        )
        angle.plot(
            t, log.q_command[:, j] / DEG, ":", color=colour, lw=1.5, label=f"{name}: commanded"
        )
        angle.plot(
            t, log.q_actual[:, j] / DEG, "-", color=colour, lw=1.2, label=f"{name}: simulated leg"
        )
    angle.set_ylabel("joint angle (deg)")
    force.plot(t, np.linalg.norm(log.force_command_N, axis=1), label="commanded added force")
    force.plot(
        t, np.linalg.norm(log.force_measured_N, axis=1), lw=0.8, alpha=0.8, label="measured force"
    )
    force.set_ylabel("‖force‖ (N)")
    shear.plot(t, log.knee_shear_command_N, label="commanded state (certified)")
    if np.isfinite(log.knee_shear_actual_N).any():
        shear.plot(
            t,
            log.knee_shear_actual_N,
            lw=0.8,
            alpha=0.8,
            label="simulated leg (every load, through stop and hold)",
        )
    shear.axhline(knee_shear_limit_N, color="k", ls="--", lw=1.0, label="limit")
    shear.set_ylabel("‖knee shear‖ (N)")
    shear.set_xlabel("time (s)")
    for axes in (angle, force, shear):
        for start, end, state in _spans(log):
            axes.axvspan(start, end, color=SHADES[state], lw=0, zorder=0)
        axes.grid(True, lw=0.3)
    handles = [Patch(color=SHADES[s], label=s.value.replace("_", " ")) for s in SHADES]
    angle.legend(fontsize=7, ncol=2, loc="best")
    force.legend(fontsize=7, loc="best")
    shear.legend(handles=shear.get_legend_handles_labels()[0] + handles, fontsize=7, loc="best")
    fig.suptitle(
        f"online correction on the simulated patient: {log.scenario.name.replace('_', ' ')}"
    )
    return fig


def write_simulation(
    log: SimulationLog,
    folder: str | Path,
    knee_shear_limit_N: float,
    extra: Callable[[Path], None] | None = None,
) -> tuple[Path, Path]:
    """Write ``simulation_<scenario>.csv`` and ``.png`` into ``folder``, both or neither.

    ``extra`` may add more files (the run's MCAP) into the same all-or-nothing folder.

    Returns
    -------
    tuple[Path, Path]
        The CSV's and the figure's paths.
    """
    folder = Path(folder)
    stem = f"simulation_{log.scenario.name}"
    with atomic_directory(folder) as tmp:
        write_log_csv(tmp / f"{stem}.csv", log)
        simulation_figure(log, knee_shear_limit_N).savefig(tmp / f"{stem}.png", dpi=110)
        if extra is not None:
            extra(tmp)
    return folder / f"{stem}.csv", folder / f"{stem}.png"
