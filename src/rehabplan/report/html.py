"""The design folder's figures and its one-file HTML report.

:func:`write_figures_and_report` saves the figures as PNG and SVG and writes ``report.html``:
a single self-contained page (inline CSS, figures embedded as base64 PNG data URIs, no
external links, the animation's script inline) built by :func:`render_report`.  It reads
clinician first: the summary (:mod:`rehabplan.report.summary`), the figures and the animation
of one cycle (:mod:`rehabplan.report.animation`); then the patient, the settings, the plan,
the indices, the margins, the full safety certificate and the model-uncertainty certificate,
each folded in ``<details>``.
The sections are in :mod:`rehabplan.report.sections`, the value formatting and tables in
:mod:`rehabplan.report.tables`.
"""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from rehabplan.errors import ModelError
from rehabplan.io.files import atomic_directory
from rehabplan.program import Program
from rehabplan.report.animation import animation_html
from rehabplan.report.figures import comparison_figure, fig2, fig3
from rehabplan.report.search_figure import search_figure
from rehabplan.report.sections import (
    ROBOT_PROGRAM,
    certificate_section,
    comparison_section,
    folded,
    margins_section,
    patient_section,
    summary_section,
    uncertainty_section,
)
from rehabplan.report.tables import esc, value_table
from rehabplan.uncertainty.files import StoredUncertainty, read_uncertainty

PNG_DPI = 110
"""Resolution of the PNG figures (dots per inch)."""

FIGURES: tuple[tuple[str, str, Callable[[Program], Figure]], ...] = (
    (
        "fig2_results",
        "Designed exercise over one cycle (paper Fig. 2)",
        lambda p: fig2(p.designed, p.model, p.settings),
    ),
    (
        "fig3_stick_figure",
        "Leg, robot force and foot velocity (paper Fig. 3)",
        lambda p: fig3(p.designed, p.model),
    ),
    ("comparison", "Designed vs conventional exercise", comparison_figure),
    ("search", "Search convergence and the finalists on both grids", search_figure),
)
"""File stem, caption and builder of each figure, in report order."""

CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1150px; color: #222; }
h1 { border-bottom: 2px solid #345; padding-bottom: .2em; }
h2 { color: #345; margin-top: 1.6em; }
table { border-collapse: collapse; margin: .5em 0 1em; }
th, td { border: 1px solid #ccc; padding: .25em .6em; text-align: left; }
th { background: #eef2f6; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.bad { color: #b00; font-weight: bold; }
.good { color: #070; }
.note { background: #fff6d6; border-left: 4px solid #e0b000; padding: .5em 1em; }
figure { margin: 1em 0; }
figure img { width: 100%; border: 1px solid #ddd; }
figcaption { font-style: italic; color: #555; }
details { margin: .4em 0; border: 1px solid #dde3ea; border-radius: 4px; padding: .3em .8em; }
details > summary { cursor: pointer; color: #345; font-weight: bold; font-size: 1.1em; }
table.summary th { text-align: left; background: #eef2f6; }
canvas { border: 1px solid #cdd5de; max-width: 100%; }
"""


def _figures_section(images: Mapping[str, bytes]) -> str:
    parts = ["<h2>Figures</h2>"]
    for stem, caption, _ in FIGURES:
        data = base64.b64encode(images[stem]).decode("ascii")
        parts.append(
            f'<figure><img alt="{esc(caption)}" src="data:image/png;base64,{data}"><figcaption>{esc(caption)}</figcaption></figure>'
        )
    return "".join(parts)


def figure_bytes(fig: Figure, fmt: str) -> bytes:
    """A figure saved as ``"png"`` (at :data:`PNG_DPI`) or ``"svg"``, in memory."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt, dpi=PNG_DPI)
    return buffer.getvalue()


def render_report(
    program: Program,
    certificate: Mapping[str, Any] | None,
    images: Mapping[str, bytes] | None = None,
    uncertainty: StoredUncertainty | None = None,
) -> str:
    """The HTML report of a program as one self-contained page.

    Parameters
    ----------
    program : Program
        The designed program.
    certificate : mapping or None
        The robot program's safety certificate; ``None`` if the robot program was not
        exported yet (the report says so).
    images : mapping of str to bytes, optional
        PNG bytes of each figure by the file stem in :data:`FIGURES`; drawn here if omitted.
    uncertainty : StoredUncertainty, optional
        The folder's probabilistic certificate, if ``rehabplan certify`` wrote one.

    Returns
    -------
    str
        The page, UTF-8 text.
    """
    if images is None:
        images = {stem: figure_bytes(build(program), "png") for stem, _, build in FIGURES}
    plan = program.designed.plan
    details = [
        patient_section(program),
        "<h2>Settings</h2>" + value_table(program.settings.to_dict()),
        "<h2>Designed plan parameters</h2>"
        + (value_table(plan.to_dict()) if plan is not None else "<p>No plan parameters.</p>"),
        comparison_section(program),
        margins_section(program),
        certificate_section(certificate),
        uncertainty_section(program, uncertainty),
    ]
    sections = [
        summary_section(program, certificate),
        _figures_section(images),
        "<h2>One cycle</h2>" + animation_html(program),
        *(folded(part) for part in details),
    ]
    title = f"rehabplan exercise program — {program.patient.sex.value}, {program.patient.height_m:g} m, {program.patient.mass_kg:g} kg"
    return (
        "<!DOCTYPE html>\n"
        f'<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title><style>{CSS}</style></head>'
        f"<body><h1>{esc(title)}</h1>" + "".join(sections) + "</body></html>\n"
    )


def read_certificate(folder: Path) -> dict[str, Any] | None:
    """The safety certificate in ``folder/robot_program.json``: its ``certificate`` entry,
    or the whole file if it has none; ``None`` if the file does not exist.

    Raises
    ------
    ModelError
        If the file is not a JSON object.
    """
    path = Path(folder) / ROBOT_PROGRAM
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ModelError(f"{path}: not valid JSON ({exc}); report not written") from None
    if not isinstance(data, dict):
        raise ModelError(
            f"{path}: expected a JSON object, got {type(data).__name__}; report not written"
        )
    certificate = data.get("certificate", data)
    if not isinstance(certificate, dict):
        raise ModelError(
            f"{path}: 'certificate' must be a JSON object, got {type(certificate).__name__}; report not written"
        )
    return certificate


def write_figures_and_report(program: Program, folder: Path) -> None:
    """Save the figures (PNG and SVG) and ``report.html`` into ``folder``.

    Every file is rendered in memory first and written only once all of them succeeded.

    Parameters
    ----------
    program : Program
        The designed program.
    folder : Path
        An existing folder (the design's output folder); its ``robot_program.json``, if
        present, supplies the safety certificate, and its ``certificate_uncertainty.json``
        the probabilistic one.
    """
    folder = Path(folder)
    certificate = read_certificate(folder)
    files: dict[str, bytes] = {}
    images: dict[str, bytes] = {}
    for stem, _, build in FIGURES:
        fig = build(program)
        images[stem] = files[f"{stem}.png"] = figure_bytes(fig, "png")
        files[f"{stem}.svg"] = figure_bytes(fig, "svg")
    files["report.html"] = render_report(
        program, certificate, images, read_uncertainty(folder)
    ).encode("utf-8")
    with atomic_directory(folder) as tmp:
        for name, data in files.items():
            (tmp / name).write_bytes(data)
