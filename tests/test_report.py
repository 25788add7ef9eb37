"""Figures and the HTML report: what they draw is the evaluation's data, the report is one
self-contained file, and a real browser renders its figures."""

from __future__ import annotations

import base64
import dataclasses
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from browser import chromium_path
from matplotlib.quiver import Quiver

import rehabplan as rp
from rehabplan.designer import design
from rehabplan.errors import ModelError, RehabPlanError
from rehabplan.evaluation.conventional import conventional_hip_top, evaluate_conventional
from rehabplan.evaluation.records import Evaluation
from rehabplan.program import Program
from rehabplan.report import (
    comparison_figure,
    fig2,
    fig3,
    moment_arm_figure,
    render_report,
    write_figures_and_report,
)
from rehabplan.report.figures import ARROW_LENGTH_M, LEG_GID, SHEAR_LIMIT_GID, VASTI
from rehabplan.report.html import FIGURES, read_certificate
from rehabplan.report.tables import split_unit
from rehabplan.search import SearchResult
from rehabplan.settings import ExerciseSettings, GASettings, LimitSettings, Settings
from rehabplan.units import DEG

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PATIENT = rp.Patient(height_m=1.75, mass_kg=70.0, sex="male", side="right")


@pytest.fixture(scope="module")
def settings() -> Settings:
    """Cheap settings with a shear limit other than the default, so the drawn limit is checked."""
    return Settings(
        exercise=ExerciseSettings(samples_per_cycle=64),
        limits=LimitSettings(knee_shear_N=30.0),
        ga=GASettings(population_size=8, max_generations=2),
    )


@pytest.fixture(scope="module")
def conventional(standard_model: rp.LegModel, settings: Settings) -> Evaluation:
    """The straight-leg raise, no robot force."""
    return evaluate_conventional(standard_model, settings)


def _stand_in(conventional: Evaluation, model: rp.LegModel, settings: Settings) -> Program:
    """A program whose 'designed' exercise is the straight-leg raise with a made-up robot force
    (sagittal, varying over the cycle), for when the tiny design search finds no feasible plan."""
    t, period = conventional.time_s, float(conventional.cycle.period)
    force = np.column_stack(
        [30.0 * np.sin(2.0 * np.pi * t / period), np.full(t.size, 10.0), np.zeros(t.size)]
    )
    designed = dataclasses.replace(conventional, name="designed", f_ext=force)
    search = SearchResult(
        names=(),
        x=np.zeros(0),
        fitness=0.0,
        violation=0.0,
        history=(),
        evaluations=0,
        termination_reason="stand-in",
        interrupted=False,
        seed=0,
        algorithm=None,
    )
    return Program.create(
        patient=PATIENT,
        settings=settings,
        seed=0,
        optimizer="ga",
        model=model,
        designed=designed,
        conventional=conventional,
        search=search,
        evidence={
            "best_E": 1.0,
            "improvements": [
                {"generation": 1, "evaluations": 10, "restart": 0, "E": 0.5},
                {"generation": 3, "evaluations": 30, "restart": 1, "E": 1.0},
            ],
            "restarts": [{"restart": 0, "best_E": 0.5, "generations": 2}],
            "finalists": [
                {"E_search_grid": 1.0, "E_dense": 0.99, "feasible_dense": True},
                {"E_search_grid": 0.9, "E_dense": 0.95, "feasible_dense": False},
            ],
        },
    )


@pytest.fixture(scope="module")
def program(standard_model: rp.LegModel, conventional: Evaluation, settings: Settings) -> Program:
    """A real design if the tiny search finds a feasible plan, else the stand-in."""
    try:
        return design(PATIENT, settings, optimizer="ga", seed=0)
    except RehabPlanError:
        return _stand_in(conventional, standard_model, settings)


@pytest.fixture(scope="module")
def design_folder(program: Program, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with the figures and report written once for the module."""
    folder = tmp_path_factory.mktemp("design")
    write_figures_and_report(program, folder)
    return folder


def _line(ax, label: str):
    (line,) = [ln for ln in ax.get_lines() if ln.get_label() == label]
    return line


# ---- Fig. 2 -------------------------------------------------------------------------------
def test_fig2_six_panels_with_the_data_and_the_limit(
    conventional: Evaluation, standard_model: rp.LegModel, settings: Settings
) -> None:
    fig = fig2(conventional, standard_model, settings)
    axes = fig.axes
    assert len(axes) == 6
    units = ["(deg)", "(deg/s)", "(deg/s²)", "(N)", "(N)", "(N)"]
    assert [ax.get_ylabel().split(" ")[-1] for ax in axes] == units

    # (a) the hip angle, closed over the cycle, peaks at the crook-lying hip flexion
    hip = _line(axes[0], "hip flexion")
    x, y = hip.get_xdata(), hip.get_ydata()
    assert x[-1] == pytest.approx(float(conventional.cycle.period)) and y[-1] == pytest.approx(y[0])
    assert y.max() == pytest.approx(conventional_hip_top(standard_model, settings) / DEG, rel=1e-3)
    # the straight-leg raise keeps the knee still, so only the hip is drawn as exercised
    assert [ln.get_label() for ln in axes[0].get_lines()] == ["hip flexion"]

    # (e) the limit line sits at the settings' limit, not the default 25 N
    (limit,) = [ln for ln in axes[4].get_lines() if ln.get_gid() == SHEAR_LIMIT_GID]
    assert np.all(np.asarray(limit.get_ydata()) == 30.0)
    shear = _line(axes[4], "shear $|F_τ|$").get_ydata()
    np.testing.assert_allclose(shear[:-1], conventional.knee.shear_magnitude_N)

    # (f) the vasti sum is the sum of the three drawn vasti
    vasti = _line(axes[5], "vasti (sum)").get_ydata()
    parts = sum(_line(axes[5], name.replace("_", " ")).get_ydata() for name in VASTI)
    np.testing.assert_allclose(vasti, parts)
    index = [standard_model.muscle_names.index(n) for n in VASTI]
    np.testing.assert_allclose(vasti[:-1], conventional.muscle_forces[:, index].sum(axis=1))


# ---- Fig. 3 -------------------------------------------------------------------------------
def test_fig3_one_arrow_pair_per_drawn_instant(program: Program) -> None:
    ev, model = program.designed, program.model
    fig = fig3(ev, model, instants=5)
    t1 = float(ev.cycle.t1[0])
    assert len(fig.axes) == 2
    for ax, in_phase in zip(fig.axes, (ev.time_s <= t1, ev.time_s > t1)):
        legs = [ln for ln in ax.get_lines() if ln.get_gid() == LEG_GID]
        quivers = [c for c in ax.collections if isinstance(c, Quiver)]
        assert len(legs) == 5
        assert len(quivers) == 2 and all(q.N == len(legs) for q in quivers)
        # each stick ends at the foot point of a sample of this phase (plot: y across, x up)
        toes = np.array([[ln.get_ydata()[-1], ln.get_xdata()[-1]] for ln in legs])
        phase_feet = ev.foot_point[in_phase, :2]
        assert all(np.min(np.linalg.norm(phase_feet - toe, axis=1)) < 1e-12 for toe in toes)
        np.testing.assert_allclose(quivers[0].X, toes[:, 1])
        np.testing.assert_allclose(quivers[0].Y, toes[:, 0])


def test_fig3_velocity_arrows_match_finite_differences_and_are_scaled(program: Program) -> None:
    ev, model = program.designed, program.model
    fig = fig3(ev, model, instants=4)
    period, n = float(ev.cycle.period), ev.time_s.size
    # central difference of the foot point over the periodic grid: an independent velocity
    fd = (np.roll(ev.foot_point, -1, axis=0) - np.roll(ev.foot_point, 1, axis=0)) / (
        2.0 * period / n
    )
    t1 = float(ev.cycle.t1[0])
    drawn_force, drawn_speed = [], []
    for ax, phase in zip(
        fig.axes, (np.flatnonzero(ev.time_s <= t1), np.flatnonzero(ev.time_s > t1))
    ):
        force, speed = [c for c in ax.collections if isinstance(c, Quiver)]
        toes = np.column_stack([force.Y, force.X])  # (x, y) of each foot point
        # the sample of this phase at each arrow's foot (lifting and lowering pass the same points)
        rows = [
            int(phase[np.argmin(np.linalg.norm(ev.foot_point[phase, :2] - toe, axis=1))])
            for toe in toes
        ]
        np.testing.assert_allclose(
            np.column_stack([speed.V, speed.U]), fd[rows, :2], atol=0.02 * np.abs(fd).max()
        )
        np.testing.assert_allclose(np.column_stack([force.V, force.U]), ev.f_ext[rows, :2])
        drawn_force.append(np.hypot(force.U, force.V))
        drawn_speed.append(np.hypot(speed.U, speed.V))
        keys = {a.text.get_text() for a in ax.artists}
        assert any(k.startswith("force ") and k.endswith(" N") for k in keys)
        assert any(k.startswith("velocity ") and k.endswith(" m/s") for k in keys)
    # the longest drawn arrow of each kind is ARROW_LENGTH_M long on the plot, in both panels
    force_max = np.concatenate(drawn_force).max()
    speed_max = np.concatenate(drawn_speed).max()
    assert speed_max > 0.0 and force_max > 0.0
    for ax in fig.axes:
        force, speed = [c for c in ax.collections if isinstance(c, Quiver)]
        assert force_max / force.scale == pytest.approx(ARROW_LENGTH_M)
        assert speed_max / speed.scale == pytest.approx(ARROW_LENGTH_M)


def test_fig3_rejects_no_instants(program: Program) -> None:
    with pytest.raises(rp.ConfigError, match="instants"):
        fig3(program.designed, program.model, instants=0)


# ---- comparison and moment arms -------------------------------------------------------------
def test_comparison_figure_bars_and_curves(program: Program) -> None:
    fig = comparison_figure(program)
    eta_ax, shear_ax, rf_ax, vasti_ax = fig.axes
    table = program.comparison()
    heights = [p.get_height() for p in eta_ax.patches]
    assert heights == pytest.approx([table["designed"]["eta"], table["conventional"]["eta"]])
    heights = [p.get_height() for p in shear_ax.patches]
    assert heights == pytest.approx(
        [table["designed"]["peak_knee_shear_N"], table["conventional"]["peak_knee_shear_N"]]
    )
    (limit,) = [ln for ln in shear_ax.get_lines() if ln.get_gid() == SHEAR_LIMIT_GID]
    assert limit.get_ydata()[0] == 30.0
    for ax, key in ((rf_ax, "peak_rectus_femoris_N"), (vasti_ax, "peak_vasti_N")):
        lines = ax.get_lines()
        assert len(lines) == 2
        for line, run in zip(lines, ("designed", "conventional")):
            assert line.get_xdata()[0] == 0.0 and line.get_xdata()[-1] == pytest.approx(100.0)
            assert np.max(line.get_ydata()) == pytest.approx(table[run][key])


def test_moment_arm_figure_curves(standard_model: rp.LegModel) -> None:
    fig = moment_arm_figure(standard_model)
    knee_ax, hip_ax = fig.axes
    vas_lat = _line(knee_ax, "vas_lat")
    angles = vas_lat.get_xdata()
    assert angles[0] == 0.0 and angles[-1] == 120.0
    q = np.zeros((1, 7))
    q[0, 3] = angles[40] * DEG
    arm_cm = (
        standard_model.moment_arms(q)[0, 3, standard_model.muscle_names.index("vas_lat")] * 100.0
    )
    assert vas_lat.get_ydata()[40] == pytest.approx(arm_cm)
    # knee: quadriceps extend (negative), hamstrings flex (positive) at 30° knee flexion
    at30 = int(np.argmin(np.abs(angles - 30.0)))
    assert _line(knee_ax, "rect_fem").get_ydata()[at30] < -2.0
    assert _line(knee_ax, "bifemlh").get_ydata()[at30] > 2.0
    hip_angles = _line(hip_ax, "iliacus").get_xdata()
    assert hip_angles[0] == -20.0 and hip_angles[-1] == 110.0
    at30 = int(np.argmin(np.abs(hip_angles - 30.0)))
    assert _line(hip_ax, "iliacus").get_ydata()[at30] > 2.0
    assert _line(hip_ax, "glut_max2").get_ydata()[at30] < -2.0
    assert knee_ax.get_ylabel() == hip_ax.get_ylabel() == "moment arm (cm)"


# ---- report -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "label", "unit", "factor"),
    [
        ("hip_flexion.angle_low_rad", "hip_flexion.angle_low", "deg", 1.0 / DEG),
        ("hip_flexion.speed_max_rad_s", "hip_flexion.speed_max", "deg/s", 1.0 / DEG),
        ("limits.rom_deg.hip_flexion", "limits.rom.hip_flexion", "deg", 1.0),
        ("limits.max_speed_deg_s", "limits.max_speed", "deg/s", 1.0),
        ("reserve_torque_N_m", "reserve_torque", "N·m", 1.0),
        ("E_tau12_J", "E_tau12", "J", 1.0),
        ("E_theta", "E_theta", "rad²/s⁵", 1.0),
        ("eta", "eta", "–", 1.0),
        ("ga.stall_generations", "ga.stall_generations", "", 1.0),
    ],
)
def test_split_unit(name: str, label: str, unit: str, factor: float) -> None:
    assert split_unit(name) == (label, unit, pytest.approx(factor))


def test_write_figures_and_report_files(design_folder: Path) -> None:
    for stem, _, _ in FIGURES:
        assert (design_folder / f"{stem}.png").read_bytes().startswith(PNG_SIGNATURE)
        assert b"<svg" in (design_folder / f"{stem}.svg").read_bytes()[:1000]
    assert {p.name for p in design_folder.iterdir()} == {
        f"{s}.{e}" for s, _, _ in FIGURES for e in ("png", "svg")
    } | {"report.html"}


def test_report_is_self_contained(design_folder: Path) -> None:
    text = (design_folder / "report.html").read_text(encoding="utf-8")
    links = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)["']""", text)
    assert len(links) == len(FIGURES)
    assert not re.search(r"<(?:link|iframe)\b", text)
    assert not re.search(r"<script[^>]*\bsrc\b", text)  # the animation's script is inline
    assert "http" not in re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", text)
    for link, (stem, _, _) in zip(links, FIGURES):
        prefix = "data:image/png;base64,"
        assert link.startswith(prefix)
        png = base64.b64decode(link[len(prefix) :], validate=True)
        assert png.startswith(PNG_SIGNATURE)
        assert png == (design_folder / f"{stem}.png").read_bytes()


def test_report_content(design_folder: Path, program: Program) -> None:
    text = (design_folder / "report.html").read_text(encoding="utf-8")
    assert '<td>height</td><td class="num">1.75</td><td>m</td>' in text
    assert "not exported yet" in text
    table = program.comparison()
    for key in ("eta", "peak_knee_shear_N", "peak_robot_force_N"):
        row = re.search(rf"<tr><td>{split_unit(key)[0]}</td>(.*?)</tr>", text).group(1)
        cells = re.findall(r"<td[^>]*>([^<]*)</td>", row)
        assert cells[:2] == [f"{table['designed'][key]:.4g}", f"{table['conventional'][key]:.4g}"]
    # each constraint's record in degrees at the edge: the hip's upper angle (at the exact
    # time of its peak), the period (whole cycle: no time) and the reserve torque (at its worst
    # sample's time)
    records = {c.name: c for c in program.designed.constraints}
    hip = records["hip_flexion.angle_high_rad"]
    assert hip.where is not None and 0.0 <= hip.where[0] < float(program.designed.cycle.period)
    values = (hip.value / DEG, hip.limit / DEG, hip.margin / DEG)
    cells = "".join(f'<td class="num">{v:.4g}</td>' for v in values)
    at = f'<td class="num">{hip.where[0]:.4g}</td>'
    assert f"<tr><td>hip_flexion.angle_high</td>{cells}<td>deg</td>{at}" in text
    row = re.search(r"<tr><td>period_high</td>(.*?)</tr>", text).group(1)
    assert re.findall(r"<td[^>]*>([^<]*)</td>", row)[4] == "–"
    (reserve,) = (c for c in program.designed.constraints if c.name == "reserve_torque_N_m")
    assert reserve.where is not None
    row = re.search(r"<tr><td>reserve_torque</td>(.*?)</tr>", text).group(1)
    cells = re.findall(r"<td[^>]*>([^<]*)</td>", row)
    assert cells[3:5] == ["N·m", f"{reserve.where[0]:.4g}"]


def test_report_shows_an_escaped_certificate(program: Program, tmp_path: Path) -> None:
    (tmp_path / "robot_program.json").write_text(
        json.dumps(
            {
                "samples_s": [0.0] * 50,
                "certificate": {
                    "passed": True,
                    "knee_shear_margin_N": 3.25,
                    "note": "<b>checked</b> & signed",
                },
            }
        )
    )
    certificate = read_certificate(tmp_path)
    assert certificate == {
        "passed": True,
        "knee_shear_margin_N": 3.25,
        "note": "<b>checked</b> & signed",
    }
    images = {stem: PNG_SIGNATURE for stem, _, _ in FIGURES}
    text = render_report(program, certificate, images)
    assert "not exported yet" not in text
    assert '<td>knee_shear_margin</td><td class="num">3.25</td><td>N</td>' in text
    assert "&lt;b&gt;checked&lt;/b&gt; &amp; signed" in text and "<b>checked</b>" not in text


def test_read_certificate_rejects_a_broken_file(tmp_path: Path) -> None:
    assert read_certificate(tmp_path) is None
    (tmp_path / "robot_program.json").write_text("{not json")
    with pytest.raises(ModelError, match="robot_program.json: not valid JSON"):
        read_certificate(tmp_path)


# ---- a real browser -------------------------------------------------------------------------


def _screenshot(chromium: str, page: Path, tmp: Path) -> np.ndarray:
    from PIL import Image

    shot = tmp / f"{page.stem}.png"
    subprocess.run(
        [
            chromium,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            f"--user-data-dir={tmp / 'profile'}",
            f"--screenshot={shot}",
            "--window-size=1200,8000",
            page.as_uri(),
        ],
        check=True,
        capture_output=True,
        timeout=120,
    )
    return np.asarray(Image.open(shot).convert("RGB")).astype(int)


def _coloured(image: np.ndarray) -> np.ndarray:
    """Strongly coloured pixels: plotted lines and bars, never the report's grey tables."""
    return image.max(axis=2) - image.min(axis=2) > 100


def _figure_boxes(image: np.ndarray) -> list[tuple[int, int]]:
    """(top, bottom) rows of each figure's frame: the 1-px #ddd border drawn round each image."""
    rows = np.flatnonzero((image == 221).all(axis=2).sum(axis=1) > image.shape[1] // 2)
    return list(zip(rows[::2], rows[1::2]))


@pytest.mark.slow
def test_report_renders_in_chromium(design_folder: Path, tmp_path: Path) -> None:
    chromium = chromium_path()
    image = _screenshot(chromium, design_folder / "report.html", tmp_path)
    assert image.std() > 20.0  # not blank
    boxes = _figure_boxes(image)
    assert len(boxes) == len(FIGURES)
    for top, bottom in boxes:
        assert bottom - top > 300  # an image of its aspect at the page's width, not an alt text
        assert _coloured(image[top + 1 : bottom]).mean() > 0.003  # lines and bars drawn in colour
    # control: the same page with undecodable images has no coloured figure area
    broken = tmp_path / "broken.html"
    text = (design_folder / "report.html").read_text(encoding="utf-8")
    broken.write_text(re.sub(r"base64,[A-Za-z0-9+/=]+", "base64,AAAA", text), encoding="utf-8")
    without = _screenshot(chromium, broken, tmp_path)
    assert _coloured(without).sum() < _coloured(image).sum() / 20


def test_report_shows_the_uncertainty_certificate(program: Program) -> None:
    """With a probabilistic certificate in the folder the report states P(exceed), its
    interval, the unbalanced samples and the driving group, and embeds its figures; without
    one it says how to make it."""
    from rehabplan.uncertainty.files import StoredUncertainty

    record = {
        "samples": 200,
        "seed": 7,
        "limits": {
            "knee_shear_N": {
                "limit": 25.0,
                "p_exceed": 0.125,
                "p_exceed_ci95": [0.08, 0.18],
                "quantiles": {"0.5": 12.5, "0.95": 31.0, "0.99": None},
            }
        },
        "unbalanced_samples": 3,
        "sensitivity": {"knee_shear_N": {"moment_arms": 4.0, "patellar_tendon": 9.5}},
    }
    images = {"uncertainty_shear.png": PNG_SIGNATURE + b"histogram"}
    text = render_report(program, None, uncertainty=StoredUncertainty(record, images))
    assert "<h2>Model uncertainty</h2>" not in text  # folded like the other details
    assert "Model uncertainty</summary>" in text
    assert "probability <strong>0.125</strong> (95 % CI 0.080–0.180)" in text
    assert "3 sampled patients could not be balanced" in text
    assert "drives the shear: <strong>patellar_tendon</strong>" in text
    encoded = base64.b64encode(images["uncertainty_shear.png"]).decode("ascii")
    assert f"data:image/png;base64,{encoded}" in text
    assert "rehabplan certify DIR" in render_report(program, None)
