"""The safety certificate and the robot program: every limit checked on the resampled program,
unsafe programs refused with nothing written, the files read back and re-certified identically,
and the command line's exit codes."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

import rehabplan as rp
from rehabplan.cli import main
from rehabplan.errors import ConfigError, ModelError, SafetyError
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.conventional import evaluate_conventional
from rehabplan.evaluation.plans import evaluate_plans
from rehabplan.exercise.limits import Constraint, check_limits
from rehabplan.exercise.plan import Plan
from rehabplan.io.outputs import write_program_outputs
from rehabplan.io.program_folder import LoadedDesign, load_design
from rehabplan.program import Program
from rehabplan.robot.base_pose import BasePose
from rehabplan.robot.certificate import ContinuityLimits, Envelope, require_safe
from rehabplan.robot.muscle_solve import solve_muscles
from rehabplan.robot.program import (
    COLUMNS,
    CSV_FILE,
    JSON_FILE,
    export_robot,
    read_robot_program,
    recertify,
)
from rehabplan.robot.resampling import ForceProfile, plan_cycle, program_samples, sample_times
from rehabplan.robot.safety import certify, certify_samples
from rehabplan.search import SearchResult
from rehabplan.settings import LimitSettings, Settings
from rehabplan.units import DEG

PATIENT = rp.Patient(height_m=1.75, mass_kg=70.0, sex="male", side="right")
HAND_SHEAR_LIMIT_N = 66.0
"""Shear limit of the hand-built program.  The model's knee shear of this small motion exceeds
the paper's 25 N even at rest, and the force design reaches 25 N for none of the small
motions tried; at 66 N the eq. 7 update is active on 30 % of the frames (force 9–20 N), so the
profile the certificate interpolates varies."""


def hand_built_program(settings: Settings | None = None, period_s: float = 6.0) -> Program:
    """Hip 0→30°, knee 0→40°, T = 6 s (or ``period_s``, the rise at its half), initial force
    20 N rotated ry = 45°."""
    settings = settings or Settings(limits=LimitSettings(knee_shear_N=HAND_SHEAR_LIMIT_N))
    model = rp.build_model(PATIENT)
    plan = Plan(
        joints=("hip_flexion", "knee_flexion"),
        alpha=np.array([30.0, 40.0]) * DEG,
        t1=np.full(2, period_s / 2.0),
        d1=np.zeros(2),
        d2=np.zeros(2),
        period=period_s,
        force_N=20.0,
        force_rz=0.0,
        force_ry=45.0 * DEG,
    )
    designed = evaluate_plans([plan], model, settings)[0]
    search = SearchResult(
        names=(),
        x=np.zeros(0),
        fitness=designed.indices.E,
        violation=designed.violation,
        history=(),
        evaluations=1,
        termination_reason="hand-built",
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
        conventional=evaluate_conventional(model, settings),
        search=search,
    )


def make_design_folder(folder: Path) -> Path:
    """A `rehabplan design` folder of the hand-built program (the same on every run: a tiny
    search finds a feasible plan for some seeds only)."""
    write_program_outputs(hand_built_program(), folder, figures=False)
    return folder


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A design folder written once for the module (tests copy it before writing into it)."""
    return make_design_folder(tmp_path_factory.mktemp("safety") / "design")


@pytest.fixture(scope="module")
def loaded(folder: Path) -> LoadedDesign:
    return load_design(folder)


@pytest.fixture(scope="module")
def certificate(loaded: LoadedDesign):
    return certify(
        loaded.plan,
        loaded.model,
        loaded.settings,
        rate_hz=200.0,
        force_profile=ForceProfile.from_evaluation(loaded.designed),
    )


def _copy(folder: Path, tmp_path: Path) -> Path:
    out = tmp_path / "design"
    out.mkdir()
    for item in folder.iterdir():
        (out / item.name).write_bytes(item.read_bytes())
    return out


# ---- sampling and the force profile ----------------------------------------------------------
def test_sample_times_cover_whole_cycles_and_end_on_the_boundary() -> None:
    t = sample_times(6.0, 200.0, cycles=2)
    assert t.size == 2401 and t[-1] == 12.0 and np.allclose(np.diff(t), 0.005)
    odd = sample_times(1.2345, 100.0)  # 123.45 steps: 124 samples k/100, then the boundary
    assert odd.size == 125 and odd[-2] == pytest.approx(1.23) and odd[-1] == 1.2345
    with pytest.raises(ConfigError, match="cycles"):
        sample_times(6.0, 200.0, cycles=0)


def test_force_profile_interpolates_the_design_is_c1_across_the_cycle_and_never_overshoots(
    loaded: LoadedDesign,
) -> None:
    ev = loaded.designed
    profile = ForceProfile.from_evaluation(ev)
    np.testing.assert_allclose(profile(ev.time_s), ev.f_ext, atol=1e-12)
    period = float(ev.cycle.period)
    np.testing.assert_allclose(profile(ev.time_s + 3 * period), ev.f_ext, atol=1e-9)
    eps = 1e-5  # one-sided finite differences on both sides of the cycle boundary
    before, after = profile(period - np.array([eps, 0.0])), profile(period + np.array([0.0, eps]))
    slope_before, slope_after = (before[1] - before[0]) / eps, (after[1] - after[0]) / eps
    scale = np.abs(np.diff(ev.f_ext, axis=0)).max() / (period / ev.time_s.size)
    np.testing.assert_allclose(slope_before, slope_after, atol=1e-2 * max(scale, 1.0))
    # between two design samples each component stays between its two sample values
    fine = np.linspace(ev.time_s[0], ev.time_s[-1], 20 * ev.time_s.size)
    values = profile(fine)
    k = np.searchsorted(ev.time_s, fine, side="right") - 1
    k1 = np.minimum(k + 1, ev.time_s.size - 1)
    low = np.minimum(ev.f_ext[k], ev.f_ext[k1]) - 1e-9
    high = np.maximum(ev.f_ext[k], ev.f_ext[k1]) + 1e-9
    assert np.all((values >= low) & (values <= high))


def test_export_corrects_the_samples_where_the_interpolated_force_exceeds_the_limit(
    loaded: LoadedDesign,
) -> None:
    from rehabplan.robot.program import program_force
    from rehabplan.robot.resampling import program_samples, sample_times

    context = Context.build(loaded.model, loaded.settings)
    t = sample_times(loaded.plan.period, 200.0)
    interpolated = ForceProfile.from_evaluation(loaded.designed)(t)
    force = program_force(loaded, context, t)
    samples = program_samples(loaded.plan, context, t, force)
    analysis = loaded.model.analyse(samples.q, samples.qd, samples.qdd)
    shear = analysis.knee_load(
        solve_muscles(analysis, context.muscles, force).forces, force
    ).shear_magnitude_N
    assert shear.max() <= loaded.settings.limits.knee_shear_N + 1e-9
    changed = np.any(force != interpolated, axis=1)
    before = analysis.knee_load(
        solve_muscles(analysis, context.muscles, interpolated).forces, interpolated
    ).shear_magnitude_N
    # only samples over the limit are touched
    assert np.all(before[changed] > loaded.settings.limits.knee_shear_N)


def test_a_non_finite_design_force_is_an_error(loaded: LoadedDesign) -> None:
    force = loaded.designed.f_ext.copy()
    force[7, 1] = np.nan
    with pytest.raises(ModelError, match="sample 7"):
        ForceProfile(float(loaded.designed.cycle.period), loaded.designed.time_s, force)


# ---- the certificate ----------------------------------------------------------------------
def test_certificate_checks_every_limit_and_passes(certificate, loaded: LoadedDesign) -> None:
    assert certificate.passed, [c.describe() for c in certificate.failed()]
    names = {c.name for c in certificate.checks}
    assert {
        "knee_shear_N",
        "robot_force_N",
        "muscle_residual_torque_N_m",
        "reserve_torque_N_m",
    } <= names
    for dof in loaded.model.dof_names:
        assert {f"{dof}.angle_low_rad", f"{dof}.angle_high_rad", f"{dof}.speed_rad_s"} <= names
    for prefix in ("continuity", "cycle_boundary"):
        assert {
            f"{prefix}.joint_angle_step_rate_rad_s",
            f"{prefix}.joint_velocity_step_rate_rad_s2",
            f"{prefix}.force_step_rate_N_s",
        } <= names
    assert certificate.samples == round(loaded.plan.period * 200) + 1
    shear = certificate.check("knee_shear_N")
    assert shear.limit == loaded.settings.limits.knee_shear_N
    assert certificate.check("robot_force_N").limit == loaded.settings.robot.max_force_N
    # the closed path returns to its start: no step across the cycle boundary
    assert certificate.check(
        "cycle_boundary.joint_angle_step_rate_rad_s"
    ).min_margin == pytest.approx(loaded.settings.limits.max_speed_deg_s * DEG, abs=1e-9)


def test_each_check_is_the_constraint_record_of_its_binding_sample(
    certificate, loaded: LoadedDesign
) -> None:
    physics = certificate.physics
    assert physics is not None
    _, samples = _samples(loaded)
    t = samples.time_s
    for check in certificate.checks:
        record = check.constraint
        assert isinstance(record, Constraint) and record.name == check.name
        assert record.where == (check.time_s, check.sample) and t[check.sample] == check.time_s
        expected = record.limit - record.value if record.upper else record.value - record.limit
        assert check.min_margin == expected and record.scale > 0.0
        assert record.violation == 0.0  # the certificate passed
    # the values are the limited quantities themselves, at the sample the record names
    shear = certificate.check("knee_shear_N")
    assert shear.value == physics.shear_N.max() and shear.sample == int(physics.shear_N.argmax())
    dof = loaded.plan.joints[1]
    i = loaded.model.dof_names.index(dof)
    low = certificate.check(f"{dof}.angle_low_rad")
    assert not low.constraint.upper and low.value == samples.q[:, i].min()
    assert certificate.check(f"{dof}.angle_high_rad").value == samples.q[:, i].max()
    assert certificate.check(f"{dof}.speed_rad_s").value == np.abs(samples.qd[:, i]).max()


def test_margins_agree_with_an_independent_dense_recomputation(
    certificate, loaded: LoadedDesign
) -> None:
    model, settings, plan = loaded.model, loaded.settings, loaded.plan
    context = Context.build(model, settings)
    # path limits: the exact extrema (polynomial roots) bound the sampled margins from below
    exact = check_limits(plan_cycle(plan, context), context.limits)
    exact_margins = dict(zip(exact.names, exact.margins))
    for joint in plan.joints:
        for kind, exact_name in (
            ("angle_low_rad", "angle_low_rad"),
            ("angle_high_rad", "angle_high_rad"),
            ("speed_rad_s", "speed_max_rad_s"),
        ):
            sampled = certificate.check(f"{joint}.{kind}").min_margin
            assert (
                exact_margins[f"{joint}.{exact_name}"] - 1e-12
                <= sampled
                <= exact_margins[f"{joint}.{exact_name}"] + 1e-4
            )

    # the knee shear where the certificate says it is closest to its limit, through the
    # model's own knee-reaction path (LegModel.knee_load, not MotionAnalysis.knee_load)
    shear = certificate.check("knee_shear_N")
    t = np.array([shear.time_s])
    force = ForceProfile.from_evaluation(loaded.designed)(t)
    s = program_samples(plan, context, t, force)
    analysis = model.analyse(
        s.q, s.qd, s.qdd, coriolis=settings.exercise.coriolis, axis=settings.knee.compression_axis
    )
    muscles = solve_muscles(analysis, context.muscles, force)
    knee = model.knee_load(
        s.q,
        s.qd,
        s.qdd,
        muscles.forces,
        force,
        coriolis=settings.exercise.coriolis,
        axis=settings.knee.compression_axis,
    )
    assert shear.limit - knee.shear_magnitude_N[0] == pytest.approx(shear.min_margin, abs=1e-9)

    # five times denser sampling (which contains every 200 Hz sample) finds a margin at most a
    # little smaller: the 200 Hz program misses no excursion of the shear or the force
    dense = certify(
        plan,
        model,
        settings,
        rate_hz=1000.0,
        force_profile=ForceProfile.from_evaluation(loaded.designed),
    )
    for name in ("knee_shear_N", "robot_force_N"):
        coarse, fine = certificate.check(name).min_margin, dense.check(name).min_margin
        assert fine <= coarse + 1e-12 and coarse - fine < 0.05


def test_a_lower_shear_limit_fails_by_exactly_the_difference(
    certificate, loaded: LoadedDesign
) -> None:
    shear = certificate.check("knee_shear_N")
    peak = shear.value
    stricter = loaded.settings.model_copy(
        update={"limits": loaded.settings.limits.model_copy(update={"knee_shear_N": peak - 1.0})}
    )
    cert = certify(
        loaded.plan,
        loaded.model,
        stricter,
        rate_hz=200.0,
        force_profile=ForceProfile.from_evaluation(loaded.designed),
    )
    assert [c.name for c in cert.failed()] == ["knee_shear_N"]
    assert cert.check("knee_shear_N").min_margin == pytest.approx(-1.0, abs=1e-9)
    assert cert.check("knee_shear_N").time_s == shear.time_s
    with pytest.raises(SafetyError, match=r"(?s)violates 1 limit.*knee_shear_N: limit"):
        require_safe(cert)


def _samples(loaded: LoadedDesign, rate_hz: float = 200.0):
    context = Context.build(loaded.model, loaded.settings)
    t = sample_times(loaded.plan.period, rate_hz)
    return context, program_samples(
        loaded.plan, context, t, ForceProfile.from_evaluation(loaded.designed)(t)
    )


def test_a_jump_and_an_open_cycle_are_caught(loaded: LoadedDesign) -> None:
    context, s = _samples(loaded)
    envelope = Envelope.build(loaded.model, loaded.settings)
    q = s.q.copy()
    q[-1, 0] += 0.05  # the last sample no longer returns to the start
    cert = certify_samples(dataclasses.replace(s, q=q), context, envelope, rate_hz=200.0)
    failed = {c.name for c in cert.failed()}
    assert failed == {
        "continuity.joint_angle_step_rate_rad_s",
        "cycle_boundary.joint_angle_step_rate_rad_s",
    }
    boundary = cert.check("cycle_boundary.joint_angle_step_rate_rad_s")
    assert boundary.min_margin == pytest.approx(envelope.max_speed_rad_s - 0.05 * 200.0, rel=1e-9)
    assert boundary.sample == s.time_s.size - 1


def test_a_force_rate_limit_is_a_continuity_limit(loaded: LoadedDesign) -> None:
    context, s = _samples(loaded)
    rate = np.linalg.norm(np.diff(s.f_ext, axis=0), axis=1).max() * 200.0
    envelope = Envelope.build(
        loaded.model, loaded.settings, ContinuityLimits(max_force_rate_N_s=max(rate / 2.0, 1e-3))
    )
    cert = certify_samples(s, context, envelope, rate_hz=200.0)
    if rate > 0.0:
        assert {c.name for c in cert.failed()} == {"continuity.force_step_rate_N_s"}
        assert cert.check("continuity.force_step_rate_N_s").min_margin == pytest.approx(
            -rate / 2.0, rel=1e-9
        )


def test_a_numerical_failure_is_never_a_pass(loaded: LoadedDesign) -> None:
    context, s = _samples(loaded)
    force = s.f_ext.copy()
    force[10] = np.nan
    cert = certify_samples(
        dataclasses.replace(s, f_ext=force),
        context,
        Envelope.build(loaded.model, loaded.settings),
        rate_hz=200.0,
    )
    assert not cert.passed
    shear = cert.check("knee_shear_N")
    assert shear.non_finite_samples == 1 and shear.sample == 10 and math.isnan(shear.min_margin)
    assert cert.to_dict()["limits"]["knee_shear"]["min_margin_N"] is None
    with pytest.raises(SafetyError, match="numerical failure"):
        require_safe(cert)


# ---- the robot program files ----------------------------------------------------------------
def test_unsafe_program_is_refused_and_leaves_no_file(
    loaded: LoadedDesign, folder: Path, tmp_path: Path
) -> None:
    out = _copy(folder, tmp_path)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    force = loaded.designed.f_ext.copy()
    force[40] += np.array([0.0, 150.0, 0.0])  # a 150 N spike at one design sample
    tampered = dataclasses.replace(
        loaded, folder=out, designed=dataclasses.replace(loaded.designed, f_ext=force)
    )
    with pytest.raises(SafetyError, match="continuity.force_step_rate_N_s"):
        export_robot(tampered)
    if np.any(loaded.designed.f_ext):  # twice the designed force overloads the knee
        with pytest.raises(SafetyError, match="knee_shear_N"):
            export_robot(
                dataclasses.replace(
                    tampered,
                    designed=dataclasses.replace(
                        loaded.designed, f_ext=2.0 * loaded.designed.f_ext
                    ),
                )
            )
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_round_trip_recomputes_an_identical_certificate(
    loaded: LoadedDesign, folder: Path, tmp_path: Path
) -> None:
    out = _copy(folder, tmp_path)
    written = export_robot(dataclasses.replace(loaded, folder=out), rate_hz=250.0)
    program = read_robot_program(out)
    again = recertify(program, load_design(out))
    assert again.passed and again.to_dict() == program.metadata["certificate"] == written.to_dict()
    assert program.time_s.size == round(loaded.plan.period * 250) + 1
    header = (out / CSV_FILE).read_text().splitlines()[0]
    assert header == ",".join(COLUMNS)
    meta = program.metadata
    assert (
        meta["sha256"]["program_json"]
        == hashlib.sha256((out / "program.json").read_bytes()).hexdigest()
    )
    assert meta["sha256"]["model_file"] == loaded.model.data.sha256
    assert meta["sampling"]["rate_hz"] == 250.0 and meta["sampling"]["cycles"] == 1
    assert meta["envelope"]["knee_shear_N"] == loaded.settings.limits.knee_shear_N
    assert set(meta["certificate"]["limits"]) >= {
        "knee_shear",
        "robot_force",
        "cycle_boundary.force_step_rate",
    }


def test_program_is_in_the_base_frame(loaded: LoadedDesign, folder: Path, tmp_path: Path) -> None:
    out = _copy(folder, tmp_path)
    pose = BasePose.from_degrees(0.1, -1.0, 0.2, 30.0, -20.0, 80.0)
    export_robot(dataclasses.replace(loaded, folder=out), base_pose=pose)
    program = read_robot_program(out)
    r = pose.rotation
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-15)
    assert np.linalg.det(r) == pytest.approx(1.0)
    # rotation order z-y-x: R e_x = the x axis turned about y by ry, then about z by rz
    rz, ry = 30.0 * DEG, -20.0 * DEG
    np.testing.assert_allclose(
        r[:, 0], [np.cos(rz) * np.cos(ry), np.sin(rz) * np.cos(ry), -np.sin(ry)], atol=1e-15
    )
    k = 333
    context = Context.build(loaded.model, loaded.settings)
    s = program_samples(loaded.plan, context, program.time_s[k : k + 1], np.zeros((1, 3)))
    foot = loaded.model.foot_point(s.q)[0]
    velocity = loaded.model.foot_jacobian(s.q)[0] @ s.qd[0]
    np.testing.assert_allclose(np.array(pose.origin_m) + r @ program.position_m[k], foot, atol=1e-8)
    np.testing.assert_allclose(r @ program.velocity_m_s[k], velocity, atol=1e-8)
    expected_force = ForceProfile.from_evaluation(loaded.designed)(program.time_s[k : k + 1])[0]
    np.testing.assert_allclose(r @ program.force_N[k], expected_force, atol=1e-6)


def test_a_changed_csv_is_detected(loaded: LoadedDesign, folder: Path, tmp_path: Path) -> None:
    out = _copy(folder, tmp_path)
    export_robot(dataclasses.replace(loaded, folder=out))
    text = (out / CSV_FILE).read_text().splitlines()
    text[5] = text[5].replace(",", ",9", 1)
    (out / CSV_FILE).write_text("\n".join(text) + "\n")
    with pytest.raises(SafetyError, match="changed after certification"):
        read_robot_program(out)


def test_bad_export_arguments(loaded: LoadedDesign) -> None:
    with pytest.raises(ConfigError, match="rate_hz"):
        export_robot(loaded, rate_hz=50.0)
    with pytest.raises(ConfigError, match="cycles"):
        export_robot(loaded, cycles=0)
    with pytest.raises(ConfigError, match="base_pose"):
        BasePose.from_degrees(0.0, 9.0, 0.0, 0.0, 0.0, 0.0)


# ---- reading a design folder ----------------------------------------------------------------
def test_load_design_reproduces_the_design(loaded: LoadedDesign, folder: Path) -> None:
    record = json.loads((folder / "program.json").read_text())
    assert loaded.designed.indices.E == pytest.approx(record["indices"]["E"], rel=1e-9)
    assert loaded.plan.joints == loaded.settings.exercise.joints
    assert loaded.program().comparison()["designed"]["eta"] == pytest.approx(
        loaded.designed.indices.eta
    )


@pytest.mark.parametrize(
    "edit, error, match",
    [
        (None, ConfigError, "program.json: not found"),
        ("{not json", ConfigError, "not valid JSON"),
        (lambda r: r.pop("parameters"), ConfigError, "missing field 'parameters'"),
        (lambda r: r["patient"].update(height_m=3.0), ConfigError, "height_m"),
        (lambda r: r.update(model_file_sha256="0" * 64), ConfigError, "model file SHA-256"),
        (
            lambda r: r["parameters"].update(period_s=r["parameters"]["period_s"] * 0.9),
            ConfigError,
            "disagree",
        ),
        (
            lambda r: r["parameters"]["si"].update(
                initial_force_N=r["parameters"]["si"]["initial_force_N"] + 1.0
            ),
            ConfigError,
            "disagree",
        ),
        (
            lambda r: r["indices"].update(E=r["indices"]["E"] + 100.0),
            ConfigError,
            "does not reproduce",
        ),
    ],
)
def test_load_design_refuses_a_bad_folder(
    folder: Path, tmp_path: Path, edit, error, match: str
) -> None:
    out = tmp_path / "empty"
    out.mkdir()
    if edit is not None:
        out = _copy(folder, tmp_path)
        if isinstance(edit, str):
            (out / "program.json").write_text(edit)
        else:
            record = json.loads((folder / "program.json").read_text())
            edit(record)
            (out / "program.json").write_text(json.dumps(record))
    with pytest.raises(error, match=match):
        load_design(out)


# ---- command line -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "args, flag",
    [
        (["--rate-hz", "50"], "--rate-hz"),
        (["--rate-hz", "1001"], "--rate-hz"),
        (["--rate-hz", "fast"], "--rate-hz"),
        (["--base-pose", "1,2,3"], "--base-pose"),
        (["--base-pose", "0,0,0,0,0,720"], "--base-pose"),
    ],
)
def test_cli_bad_flags_exit_2_naming_the_flag(
    folder: Path, args: list[str], flag: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["export", "robot", str(folder), *args]) == 2
    assert flag in capsys.readouterr().err
    assert not (folder / CSV_FILE).exists()


@pytest.mark.slow
def test_cli_export_robot_and_report(
    folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = _copy(folder, tmp_path)
    assert (
        main(["export", "robot", str(out), "--rate-hz", "100", "--base-pose=-0.15,-1.25,0,90,0,90"])
        == 0
    )
    assert "certificate passed" in capsys.readouterr().err
    assert json.loads((out / JSON_FILE).read_text())["certificate"]["passed"] is True
    assert main(["export", "robot", str(tmp_path / "missing")]) == 2
    assert main(["report", str(out)]) == 0
    page = (out / "report.html").read_text()
    assert (
        "Safety certificate" in page
        and "not exported yet" not in page
        and "knee_shear.min_margin" in page
    )


def test_cli_refuses_an_unsafe_program_with_exit_4(
    loaded: LoadedDesign,
    folder: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """An export whose robot may push only half the designed peak force (the envelope is
    tightened at export time): refused with exit 4, nothing written."""
    peak = float(np.linalg.norm(loaded.designed.f_ext, axis=1).max())
    if peak == 0.0:
        pytest.skip("the design applies no robot force")
    out = _copy(folder, tmp_path)
    build = Envelope.build.__func__

    def tight(cls, model, settings, continuity=None):
        robot = settings.robot.model_copy(update={"max_force_N": peak / 2.0})
        return build(cls, model, settings.model_copy(update={"robot": robot}), continuity)

    monkeypatch.setattr(Envelope, "build", classmethod(tight))
    assert main(["export", "robot", str(out)]) == 4
    assert "robot_force" in capsys.readouterr().err
    assert not (out / CSV_FILE).exists() and not (out / JSON_FILE).exists()
