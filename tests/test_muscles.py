"""Tests of the muscles package: the compiled kernel against the NumPy reference solver, the
reserve actuators, the KKT sensitivity of the force design, and the recorded search frames."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import reference_solver
from test_distribution import GROUPS, leg_problems
from test_force_design import PAPER_PLAN

import rehabplan as rp
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.plans import evaluate
from rehabplan.muscles import TOLERANCES, ascent, distribute_forces
from rehabplan.muscles.reserves import RESERVE_AREA_M2_PER_N_M, Reserves
from rehabplan.robot.force_design import shear_jacobian
from rehabplan.robot.force_direction import force_direction
from rehabplan.robot.muscle_solve import solve_muscles
from rehabplan.settings import Settings

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import bench_distribution  # noqa: E402

SEARCH_FRAMES = bench_distribution.SEARCH_FRAMES


def load_search_frames(n: int) -> tuple[np.ndarray, ...]:
    """The first ``n`` recorded search frames (see ``benchmarks/bench_distribution.py``)."""
    frames = bench_distribution.search_frames()
    return (
        frames.moment_arms[:n],
        frames.torques[:n],
        frames.pcsa,
        frames.f_min[:n],
        frames.f_max[:n],
        frames.groups,
    )


def test_top_level_import_is_the_solver() -> None:
    import rehabplan

    assert rehabplan.distribute_forces is distribute_forces
    from rehabplan.muscles.distribution import distribute_forces as home

    assert home is distribute_forces


@pytest.mark.parametrize("grouped", [False, True])
def test_kernel_matches_the_numpy_reference(grouped: bool) -> None:
    """The compiled kernel runs the reference algorithm: same verdicts, same optimum (to
    rounding), on ordinary and on unreachable frames."""
    groups = GROUPS if grouped else None
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(400, seed=5, grouped=grouped)
    torques[:60] *= np.linspace(1.5, 8.0, 60)[:, None]
    ours = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups)
    ref = reference_solver.distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups)
    np.testing.assert_array_equal(ours.feasible, ref.feasible)
    assert not ours.feasible[:60].all() and ours.feasible[60:].all()
    np.testing.assert_allclose(ours.objective, ref.objective, rtol=1e-9)
    np.testing.assert_allclose(
        np.linalg.norm(ours.residual_torque, axis=1),
        np.linalg.norm(ref.residual_torque, axis=1),
        atol=1e-7,
    )


@pytest.mark.skipif(not SEARCH_FRAMES.exists(), reason="recorded frames not present")
def test_recorded_search_frames_match_the_reference() -> None:
    """On frames a real design search produced (many at the edge of feasibility), the kernel
    gives the reference's verdicts and optimum."""
    arms, torques, pcsa, f_min, f_max, groups = load_search_frames(600)
    ours = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups)
    ref = reference_solver.distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups)
    np.testing.assert_array_equal(ours.feasible, ref.feasible)
    both = ours.feasible
    np.testing.assert_allclose(ours.objective[both], ref.objective[both], rtol=1e-9)
    tau_scale = np.abs(torques).max(axis=1)
    assert (np.abs(ours.residual_torque[both]).max(axis=1) <= 1e-9 * tau_scale[both] + 1e-9).all()


@pytest.mark.skipif(not SEARCH_FRAMES.exists(), reason="recorded frames not present")
def test_curvature_floor_changes_the_path_not_the_solution(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The Newton direction's curvature floor at a switching group (``kink``) only steers the
    ascent: with it off (exact Newton directions throughout) the recorded search frames get the
    same verdicts and the same optimum."""
    arms, torques, pcsa, f_min, f_max, groups = load_search_frames(1000)
    ours = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups)
    exact = replace(TOLERANCES, kink=0.0, kink_cap=0.0).kernel_parameters()
    monkeypatch.setattr(ascent, "_PARAMETERS", exact)
    plain = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups)
    np.testing.assert_array_equal(ours.feasible, plain.feasible)
    assert 0 < ours.feasible.sum() < ours.feasible.size  # both kinds of frame are present
    both = ours.feasible
    np.testing.assert_allclose(ours.objective[both], plain.objective[both], rtol=1e-9)
    np.testing.assert_allclose(
        np.linalg.norm(ours.residual_torque, axis=1),
        np.linalg.norm(plain.residual_torque, axis=1),
        atol=1e-7,
    )


def test_tolerances_are_one_frozen_record() -> None:
    with pytest.raises(AttributeError):
        TOLERANCES.tol = 1e-6  # type: ignore[misc]
    assert len(TOLERANCES.kernel_parameters()) == 11


def test_reserves_extend_the_actuators() -> None:
    reserves = Reserves((4, 6), 50.0, 7)
    arms = np.zeros((3, 7, 2))
    f_min, f_max = np.zeros((3, 2)), np.ones((3, 2))
    out_arms, out_min, out_max, pcsa, groups = reserves.extend(
        arms, f_min, f_max, np.ones(2), np.array([0, 0])
    )
    assert out_arms.shape == (3, 7, 6)
    np.testing.assert_array_equal(out_arms[0, :, 2:], reserves.arms)
    np.testing.assert_array_equal(reserves.arms[4], [1.0, -1.0, 0.0, 0.0])
    np.testing.assert_array_equal(out_max[:, 2:], 50.0)
    np.testing.assert_array_equal(out_min[:, 2:], 0.0)
    np.testing.assert_array_equal(pcsa[2:], RESERVE_AREA_M2_PER_N_M)
    np.testing.assert_array_equal(groups, [0, 0, 1, 2, 3, 4])


def test_shear_jacobian_matches_finite_differences(standard_model: rp.LegModel) -> None:
    """The KKT sensitivity of the knee shear to the robot force agrees with central finite
    differences of the whole chain (muscles re-solved) on frames whose active set a 1e-3 N
    probe does not change."""
    settings = Settings()
    plan = PAPER_PLAN
    ev = evaluate(plan, standard_model, settings)
    analysis = standard_model.analyse(ev.q, ev.qd, ev.qdd, axis=settings.knee.compression_axis)
    muscles = Context.build(standard_model, settings).muscles
    rows = np.arange(0, analysis.n_frames, 10)
    sub = analysis.take(rows)
    force = np.tile(12.0 * force_direction(plan.force_rz, plan.force_ry), (rows.size, 1))
    base = solve_muscles(sub, muscles, force)
    assert base.feasible.all()
    jac = shear_jacobian(sub, muscles, base)

    def shear(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dist = solve_muscles(sub, muscles, f)
        knee = sub.knee_load(dist.forces, f)
        axis = knee.axis
        tibia = knee.force_N - (knee.force_N @ axis)[:, None] * axis
        pelvis = np.einsum("nij,nj->ni", sub.tibia_rotation, tibia) * sub.mirror
        return pelvis, dist.excitation > 0.0

    h = 1e-3
    active = base.excitation > 0.0
    numeric = np.zeros_like(jac)
    same = np.ones(rows.size, dtype=bool)
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        plus, on_plus = shear(force + step)
        minus, on_minus = shear(force - step)
        numeric[:, :, axis] = (plus - minus) / (2 * h)
        same &= (on_plus == active).all(axis=1) & (on_minus == active).all(axis=1)
    assert same.sum() >= rows.size // 2
    scale = np.abs(numeric[same]).max()
    np.testing.assert_allclose(jac[same], numeric[same], atol=1e-5 * scale)
    # the muscles' response matters: the Jacobian is not the one with the muscles held
    held = np.zeros_like(jac)
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        knee = [sub.knee_load(base.forces, force + sign * step) for sign in (1.0, -1.0)]
        tibia = [k.force_N - (k.force_N @ k.axis)[:, None] * k.axis for k in knee]
        pelvis = [np.einsum("nij,nj->ni", sub.tibia_rotation, t) * sub.mirror for t in tibia]
        held[:, :, axis] = (pelvis[0] - pelvis[1]) / (2 * h)
    assert np.abs(jac - held).max() > 0.05 * np.abs(held).max()
