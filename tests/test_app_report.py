"""The report reads clinician first, like the app's design page: summary, figures, the
animation of one cycle, then everything else folded in ``<details>``."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest

import rehabplan as rp
from rehabplan.evaluation.conventional import evaluate_conventional
from rehabplan.program import Program
from rehabplan.report import render_report
from rehabplan.report.animation import animation_data, animation_script
from rehabplan.report.html import FIGURES
from rehabplan.search import SearchResult
from rehabplan.settings import ExerciseSettings, LimitSettings, Settings

PATIENT = rp.Patient(height_m=1.75, mass_kg=70.0, sex="male", side="right")
CERTIFICATE = {
    "passed": True,
    "rate_hz": 200.0,
    "samples": 801,
    "duration_s": 4.0,
    "limits": {
        "knee_shear": {"limit_N": 30.0, "min_margin_N": 1.25, "passed": True},
        "robot_force": {"limit_N": 200.0, "min_margin_N": 170.0, "passed": True},
    },
}


@pytest.fixture(scope="module")
def program(standard_model: rp.LegModel) -> Program:
    """The straight-leg raise as 'designed', with a made-up force that has all three parts."""
    settings = Settings(
        exercise=ExerciseSettings(samples_per_cycle=64), limits=LimitSettings(knee_shear_N=30.0)
    )
    conventional = evaluate_conventional(standard_model, settings)
    t, period = conventional.time_s, float(conventional.cycle.period)
    force = np.column_stack(
        [30.0 * np.sin(2 * np.pi * t / period), np.full(t.size, 10.0), np.full(t.size, -4.0)]
    )
    designed = dataclasses.replace(conventional, name="designed", f_ext=force)
    search = SearchResult((), np.zeros(0), 0.0, 0.0, (), 0, "stand-in", False, 0, None)
    return Program.create(
        patient=PATIENT,
        settings=settings,
        seed=0,
        optimizer="ga",
        model=standard_model,
        designed=designed,
        conventional=conventional,
        search=search,
    )


@pytest.fixture(scope="module")
def page(program: Program) -> str:
    images = {stem: b"\x89PNG fake" for stem, _, _ in FIGURES}
    return render_report(program, CERTIFICATE, images)


def test_the_summary_figures_and_animation_come_first_the_rest_folded(page: str) -> None:
    marks = [
        "<h2>Summary</h2>",
        "<h2>Figures</h2>",
        "<h2>One cycle</h2>",
        "<details><summary>Patient</summary>",
        "<details><summary>Settings</summary>",
        "<details><summary>Designed plan parameters</summary>",
        "<details><summary>Indices: designed vs conventional exercise</summary>",
        "<details><summary>Constraint margins of the designed exercise</summary>",
        "<details><summary>Safety certificate</summary>",
        "<details><summary>Model uncertainty</summary>",
    ]
    positions = [page.index(m) for m in marks]
    assert positions == sorted(positions)
    assert page.count("<details>") == page.count("</details>") == 7
    # the certificate's table is inside its <details>, after the figures
    certificate = page[page.index("<details><summary>Safety certificate</summary>") :]
    assert "knee_shear.min_margin" in certificate.split("</details>")[0]
    assert "knee_shear.min_margin" not in page[: page.index("<h2>One cycle</h2>")]


def test_the_summary_states_the_programs_key_numbers(page: str, program: Program) -> None:
    d, c = program.comparison()["designed"], program.comparison()["conventional"]
    summary = page[page.index("<h2>Summary</h2>") : page.index("<h2>Figures</h2>")]
    assert f"{d['eta']:.1%}" in summary and f"{c['eta']:.1%}" in summary
    assert f"{d['peak_knee_shear_N']:.1f} N" in summary and "limit 30 N" in summary
    assert f"{d['period_s']:.2f} s" in summary
    assert f"{d['peak_robot_force_N']:.1f} N" in summary
    assert ">passed<" in summary and "tightest knee_shear: 1.25 N" in summary


def test_the_animation_is_inline_and_carries_the_cycles_values(page: str, program: Program) -> None:
    assert animation_script() in page
    assert not re.search(r"<script[^>]*\bsrc\b", page)
    call = re.search(
        r"rehabplanAnimation\(document\.getElementById\(\"leg-animation\"\), (\{.*?\})\);", page
    )
    data = json.loads(call.group(1))
    assert data == animation_data(program)
    ev, names = program.designed, program.model.dof_names
    assert len(data["t"]) == ev.time_s.size
    np.testing.assert_allclose(data["knee"], ev.q[:, names.index("knee_flexion")], atol=1e-6)
    np.testing.assert_allclose(data["fx"], ev.f_ext[:, 0], atol=1e-4)
    np.testing.assert_allclose(data["fz"], -4.0)
