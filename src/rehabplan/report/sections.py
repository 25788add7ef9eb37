"""The report's sections, each an HTML fragment headed by its ``<h2>``: the patient, the
safety and model-uncertainty certificates, the indices, the constraint margins and the
clinician's summary (:func:`folded` folds one in ``<details>``)."""

from __future__ import annotations

import base64
from collections.abc import Mapping
from typing import Any

from rehabplan.program import Program
from rehabplan.report.summary import clinician_summary
from rehabplan.report.tables import esc, format_value, html_table, split_unit, value_table
from rehabplan.uncertainty.files import StoredUncertainty

ROBOT_PROGRAM = "robot_program.json"
"""The robot export whose safety certificate the report shows, if the folder holds it."""


def patient_section(program: Program) -> str:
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
        + html_table(("quantity", "value", "unit"), rows, numeric=(1,))
        + "<h2>Provenance</h2>"
        + html_table(("item", "value"), provenance)
    )


def certificate_section(certificate: Mapping[str, Any] | None) -> str:
    if certificate is None:
        return (
            "<h2>Safety certificate</h2>"
            f'<p class="note">The robot program was not exported yet ({esc(ROBOT_PROGRAM)} is not in this folder), '
            "so there is no safety certificate for this design.</p>"
        )
    return "<h2>Safety certificate</h2>" + value_table(certificate)


def uncertainty_section(program: Program, stored: StoredUncertainty | None) -> str:
    """The probabilistic certificate (``rehabplan certify``) and, for a robust design, its
    scenarios."""
    parts = ["<h2>Model uncertainty</h2>"]
    robust = program.evidence.get("robust")
    if robust is not None:
        margin = robust.get("margin_N", 0.0)
        held = f" less a {margin:g} N margin" if margin else ""
        parts.append(
            f"<p>Robust design: the knee-shear limit{held} was held on {robust['required']} of "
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
                f" The parameter group that drives the shear: <strong>{esc(driver)}</strong>."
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
        html_table(
            ("limit", "P(exceed)", "95 % CI", "median peak", "95 % peak", "99 % peak"),
            rows,
            numeric=(1, 3, 4, 5),
        )
    )
    if mu:
        parts.append(
            html_table(
                ("parameter group", "Morris μ* of the peak knee shear (N)"),
                [(g, format_value(v)) for g, v in sorted(mu.items(), key=lambda kv: -kv[1])],
                numeric=(1,),
            )
        )
    for name, data in sorted(stored.images.items()):
        encoded = base64.b64encode(data).decode("ascii")
        parts.append(
            f'<figure><img alt="{esc(name)}" src="data:image/png;base64,{encoded}"></figure>'
        )
    return "".join(parts)


def comparison_section(program: Program) -> str:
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
        + html_table(("quantity", "designed", "conventional", "unit"), rows, numeric=(1, 2))
    )


def margins_section(program: Program) -> str:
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
    head = html_table(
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


_OK_CLASS = {True: " good", False: " bad", None: ""}
"""Summary cell class by :attr:`~rehabplan.report.summary.SummaryItem.ok`."""


def summary_section(program: Program, certificate: Mapping[str, Any] | None) -> str:
    items = clinician_summary(
        program.comparison(), program.settings.limits.knee_shear_N, certificate
    )
    rows = "".join(
        f'<tr><th>{esc(i.label)}</th><td class="num{_OK_CLASS[i.ok]}">{esc(i.value)}</td><td>{esc(i.reference)}</td></tr>'
        for i in items
    )
    return f'<h2>Summary</h2><table class="summary"><tbody>{rows}</tbody></table>'


def folded(section: str) -> str:
    """A section folded in ``<details>``, its ``<h2>`` heading as the summary line."""
    head, _, body = section.partition("</h2>")
    return f"<details><summary>{head.removeprefix('<h2>')}</summary>{body}</details>"
