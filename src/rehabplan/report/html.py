"""The design folder's figures and its one-file HTML report.

:func:`write_figures_and_report` saves the figures as PNG and SVG and writes ``report.html``:
a single self-contained page (inline CSS, figures embedded as base64 PNG data URIs, no
external links, the animation's script inline) built by :func:`render_report`.  It reads
clinician first: the summary (:mod:`rehabplan.report.summary`), the figures and the animation
of one cycle (:mod:`rehabplan.report.animation`); then the patient, the settings, the plan,
the indices, the margins, the full safety certificate and the model-uncertainty certificate,
each folded in ``<details>``.
Values are shown at the edge units of the package: angles in degrees, every other value in
the SI unit its name ends with; every text is escaped.
"""

from __future__ import annotations

import base64
import html
import io
import json
import numbers
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from rehabplan.errors import ModelError
from rehabplan.io.files import atomic_directory
from rehabplan.program import Program
from rehabplan.report.animation import animation_html
from rehabplan.report.figures import comparison_figure, fig2, fig3
from rehabplan.report.search_figure import search_figure
from rehabplan.report.summary import clinician_summary
from rehabplan.uncertainty.files import StoredUncertainty, read_uncertainty
from rehabplan.units import DEG, unit_suffix

PNG_DPI = 110
"""Resolution of the PNG figures (dots per inch)."""
ROBOT_PROGRAM = "robot_program.json"
"""The robot export whose safety certificate the report shows, if the folder holds it."""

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

SHOWN_IN_DEGREES = {"rad": "deg", "rad/s": "deg/s", "rad/s²": "deg/s²", "rad/s³": "deg/s³"}
"""Angular units the report shows in degrees (values times 180/π)."""
NAMED_UNITS = {
    "eta": "–",
    "E_f": "N·s",
    "E_theta": "rad²/s⁵",
    "E_tau": "N²·m²/s",
    "E": "N·s",
    "cycles": "–",
}
"""Units of the index names that carry none in a suffix (paper eq. 8–14)."""
LIST_SHOWN = 8
"""Lists longer than this are summarised by their length."""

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


def _esc(value: object) -> str:
    return html.escape(str(value), quote=True)


def split_unit(name: str) -> tuple[str, str, float]:
    """Label, displayed unit and conversion factor of a value named ``name``.

    The unit comes from the last dotted part of ``name`` that ends with a unit suffix
    (:func:`rehabplan.units.unit_suffix`: ``limits.rom_deg.hip_flexion`` → deg) or from
    :data:`NAMED_UNITS`; radians become degrees.  The label is ``name`` without that suffix.
    """
    parts = name.split(".")
    for k in range(len(parts) - 1, -1, -1):
        if parts[k] in NAMED_UNITS:
            return name, NAMED_UNITS[parts[k]], 1.0
        stem, unit = unit_suffix(parts[k])
        if unit:
            parts[k] = stem
            label = ".".join(parts)
            if unit in SHOWN_IN_DEGREES:
                return label, SHOWN_IN_DEGREES[unit], 1.0 / DEG
            return label, unit, 1.0
    return name, "", 1.0


def format_value(value: object, factor: float = 1.0) -> str:
    """Text of a value: numbers to 4 significant digits (times ``factor``), integers exactly,
    short lists item by item, long lists by their length."""
    if isinstance(value, str):
        return value
    if value is None:
        return "–"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, numbers.Integral) and factor == 1.0:
        return str(int(value))
    if isinstance(value, numbers.Real):
        return f"{float(value) * factor:.4g}"
    if isinstance(value, (list, tuple)):
        if len(value) > LIST_SHOWN:
            return f"{len(value)} values"
        return "[" + ", ".join(format_value(v, factor) for v in value) + "]"
    return str(value)


def flatten(values: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(dotted name, leaf value) pairs of a nested mapping; lists of mappings are indexed."""
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            yield from flatten(value, f"{name}.")
        elif isinstance(value, (list, tuple)) and any(isinstance(v, Mapping) for v in value):
            for i, item in enumerate(value):
                if isinstance(item, Mapping):
                    yield from flatten(item, f"{name}[{i}].")
                else:
                    yield f"{name}[{i}]", item
        else:
            yield name, value


def _table(
    header: tuple[str, ...], rows: Sequence[tuple[str, ...]], numeric: tuple[int, ...] = ()
) -> str:
    """An HTML table; every cell is escaped here, columns in ``numeric`` right-aligned."""
    head = "".join(f"<th>{_esc(h)}</th>" for h in header)
    body = "".join(
        "<tr>"
        + "".join(
            f'<td class="num">{_esc(c)}</td>' if i in numeric else f"<td>{_esc(c)}</td>"
            for i, c in enumerate(row)
        )
        + "</tr>"
        for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _value_table(values: Mapping[str, Any]) -> str:
    rows = []
    for name, value in flatten(values):
        label, unit, factor = split_unit(name)
        rows.append((label, format_value(value, factor), unit))
    return _table(("quantity", "value", "unit"), rows, numeric=(1,))


def _patient_section(program: Program) -> str:
    p = program.patient
    rows = [
        ("height", format_value(p.height_m), "m"),
        ("mass", format_value(p.mass_kg), "kg"),
        ("sex", p.sex.value, ""),
        ("exercised side", p.side.value, ""),
    ]
    provenance = [
        ("rehabplan version", program.version),
        ("optimiser", program.optimizer),
        ("seed", str(program.seed)),
        ("model file SHA-256", program.model_sha256),
    ]
    return (
        "<h2>Patient</h2>"
        + _table(("quantity", "value", "unit"), rows, numeric=(1,))
        + "<h2>Provenance</h2>"
        + _table(("item", "value"), provenance)
    )


def _certificate_section(certificate: Mapping[str, Any] | None) -> str:
    if certificate is None:
        return (
            "<h2>Safety certificate</h2>"
            f'<p class="note">The robot program was not exported yet ({_esc(ROBOT_PROGRAM)} is not in this folder), '
            "so there is no safety certificate for this design.</p>"
        )
    return "<h2>Safety certificate</h2>" + _value_table(certificate)


def _uncertainty_section(program: Program, stored: StoredUncertainty | None) -> str:
    """The probabilistic certificate (``rehabplan certify``) and, for a robust design, its
    scenarios."""
    parts = ["<h2>Model uncertainty</h2>"]
    robust = program.evidence.get("robust")
    if robust is not None:
        parts.append(
            f"<p>Robust design: the knee-shear limit was held on {robust['required']} of "
            f"{robust['scenarios']} sampled patient models (their peak shear "
            f"{robust['required_peak_shear_N']:.1f} N at that order); the program keeps "
            f"{robust['nominal_shear_margin_N']:.1f} N of shear margin on the nominal model.</p>"
        )
    if stored is None:
        parts.append(
            '<p class="note">No probabilistic certificate in this folder: '
            "<code>rehabplan certify DIR</code> evaluates the program on sampled patients.</p>"
        )
        return "".join(parts)
    record = stored.record
    shear = record["limits"].get("knee_shear_N")
    mu = record["sensitivity"].get("knee_shear_N", {})
    if shear is not None:
        lo, hi = shear["p_exceed_ci95"]
        driver = max(mu, key=mu.get) if mu else None
        parts.append(
            f"<p>On {record['samples']} sampled patients (seed {record['seed']}) the peak knee "
            f"shear exceeds its {shear['limit']:g} N limit with probability "
            f"<strong>{shear['p_exceed']:.3f}</strong> (95 % CI {lo:.3f}–{hi:.3f}); "
            f"{record['unbalanced_samples']} sampled patients could not be balanced and count "
            "as exceeding."
            + (
                f" The parameter group that drives the shear: <strong>{_esc(driver)}</strong>."
                if driver
                else ""
            )
            + "</p>"
        )
    rows = [
        (
            name,
            format_value(entry["p_exceed"]),
            format_value(entry["p_exceed_ci95"]),
            *(format_value(entry["quantiles"].get(q)) for q in ("0.5", "0.95", "0.99")),
        )
        for name, entry in record["limits"].items()
    ]
    parts.append(
        _table(
            ("limit", "P(exceed)", "95 % CI", "median peak", "95 % peak", "99 % peak"),
            rows,
            numeric=(1, 3, 4, 5),
        )
    )
    if mu:
        parts.append(
            _table(
                ("parameter group", "Morris μ* of the peak knee shear (N)"),
                [(g, format_value(v)) for g, v in sorted(mu.items(), key=lambda kv: -kv[1])],
                numeric=(1,),
            )
        )
    for name, data in sorted(stored.images.items()):
        encoded = base64.b64encode(data).decode("ascii")
        parts.append(
            f'<figure><img alt="{_esc(name)}" src="data:image/png;base64,{encoded}"></figure>'
        )
    return "".join(parts)


def _comparison_section(program: Program) -> str:
    table = program.comparison()
    rows = []
    for name in table["designed"]:
        label, unit, factor = split_unit(name)
        rows.append(
            (
                label,
                format_value(table["designed"][name], factor),
                format_value(table["conventional"][name], factor),
                unit,
            )
        )
    return (
        "<h2>Indices: designed vs conventional exercise</h2>"
        "<p>Session indices accumulate over the session's cycles; η and the peaks are per cycle.</p>"
        + _table(("quantity", "designed", "conventional", "unit"), rows, numeric=(1, 2))
    )


def _margins_section(program: Program) -> str:
    ev = program.designed
    rows = []
    for c in ev.constraints:
        label, unit, factor = split_unit(c.name)
        rows.append(
            (
                label,
                format_value(c.value, factor),
                format_value(c.limit, factor),
                format_value(c.margin, factor),
                unit,
                format_value(None if c.where is None else c.where[0]),
                "met" if c.margin >= 0.0 else "VIOLATED",
            )
        )
    status = (
        '<span class="good">all constraints met</span>'
        if ev.feasible
        else '<span class="bad">some constraints are violated</span>'
    )
    head = _table(
        ("constraint", "worst value", "limit", "minimum margin", "unit", "at t (s)", "status"),
        rows,
        numeric=(1, 2, 3, 5),
    )
    return (
        "<h2>Constraint margins of the designed exercise</h2><p>Margin ≥ 0 means satisfied at "
        "every sample; the angle and speed limits are exact between samples (at the time of the "
        "extremum), the timing limits bind on the whole cycle (no time): "
        f"{status}.</p>{head}"
    )


def _figures_section(images: Mapping[str, bytes]) -> str:
    parts = ["<h2>Figures</h2>"]
    for stem, caption, _ in FIGURES:
        data = base64.b64encode(images[stem]).decode("ascii")
        parts.append(
            f'<figure><img alt="{_esc(caption)}" src="data:image/png;base64,{data}"><figcaption>{_esc(caption)}</figcaption></figure>'
        )
    return "".join(parts)


_OK_CLASS = {True: " good", False: " bad", None: ""}
"""Summary cell class by :attr:`~rehabplan.report.summary.SummaryItem.ok`."""


def _summary_section(program: Program, certificate: Mapping[str, Any] | None) -> str:
    items = clinician_summary(
        program.comparison(), program.settings.limits.knee_shear_N, certificate
    )
    rows = "".join(
        f'<tr><th>{_esc(i.label)}</th><td class="num{_OK_CLASS[i.ok]}">{_esc(i.value)}</td><td>{_esc(i.reference)}</td></tr>'
        for i in items
    )
    return f'<h2>Summary</h2><table class="summary"><tbody>{rows}</tbody></table>'


def _folded(section: str) -> str:
    """A section folded in ``<details>``, its ``<h2>`` heading as the summary line."""
    head, _, body = section.partition("</h2>")
    return f"<details><summary>{head.removeprefix('<h2>')}</summary>{body}</details>"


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
        _patient_section(program),
        "<h2>Settings</h2>" + _value_table(program.settings.to_dict()),
        "<h2>Designed plan parameters</h2>"
        + (_value_table(plan.to_dict()) if plan is not None else "<p>No plan parameters.</p>"),
        _comparison_section(program),
        _margins_section(program),
        _certificate_section(certificate),
        _uncertainty_section(program, uncertainty),
    ]
    sections = [
        _summary_section(program, certificate),
        _figures_section(images),
        "<h2>One cycle</h2>" + animation_html(program),
        *(_folded(part) for part in details),
    ]
    title = f"rehabplan exercise program — {program.patient.sex.value}, {program.patient.height_m:g} m, {program.patient.mass_kg:g} kg"
    return (
        "<!DOCTYPE html>\n"
        f'<html lang="en"><head><meta charset="utf-8"><title>{_esc(title)}</title><style>{CSS}</style></head>'
        f"<body><h1>{_esc(title)}</h1>" + "".join(sections) + "</body></html>\n"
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
