"""The force design's margin against the patient's muscle torque (rehabplan.robot.torque_margin).

Properties of any plan: the torque slope is the muscles' part of the force design's shear
Jacobian, the margin is ≥ 0 and scales with the radius, r = 0 is the plain design bit for bit,
and every frame the design reports feasible keeps shear + margin ≤ target.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import rehabplan as rp
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.plans import evaluate
from rehabplan.exercise.plan import Plan
from rehabplan.robot.force_design import design_force, shear_jacobian, shear_vector
from rehabplan.robot.force_direction import force_direction
from rehabplan.robot.muscle_solve import solve_muscles
from rehabplan.robot.torque_margin import (
    TOLERANCE_N,
    design_force_with_torque_margin,
    torque_margin_N,
    torque_shear_slope,
)
from rehabplan.settings import Settings, settings_from_dict

FIXTURE = Path(__file__).parent / "fixtures" / "force_design_plans.json"
PLAN = Plan.from_dict(json.loads(FIXTURE.read_text())["paper"]["plan"])
QUICK = {"exercise": {"samples_per_cycle": 48, "search_samples_per_cycle": 16}}


@pytest.fixture(scope="module")
def case(standard_model: rp.LegModel):
    settings = settings_from_dict(QUICK)
    ev = evaluate(PLAN, standard_model, settings)
    analysis = standard_model.analyse(
        ev.q,
        ev.qd,
        ev.qdd,
        coriolis=settings.exercise.coriolis,
        axis=settings.knee.compression_axis,
    )
    muscles = Context.build(standard_model, settings).muscles
    dofs = np.array([standard_model.dof_names.index(j) for j in settings.exercise.joints])
    f0 = np.tile(
        PLAN.force_N * force_direction(PLAN.force_rz, PLAN.force_ry), (analysis.n_frames, 1)
    )
    return settings, analysis, muscles, dofs, f0


def _design(case, radius: float):
    settings, analysis, muscles, dofs, f0 = case
    return design_force_with_torque_margin(
        analysis,
        muscles,
        f0,
        settings.limits.knee_shear_N,
        radius_N_m=radius,
        dofs=dofs,
        max_force_N=settings.robot.max_force_N,
        margin_N=settings.robot.shear_margin_N + settings.robot.online_margin_N,
        max_update_steps=settings.robot.max_update_steps,
        max_exact_steps=settings.robot.max_exact_steps,
    )


def test_torque_slope_is_the_muscles_part_of_the_force_jacobian(case) -> None:
    # a robot force F changes the muscles' torque by −Jᵀ diag(mirror) F and the reaction
    # directly by −diag(mirror) F: the force Jacobian is the torque slope through −Jᵀ plus that
    _, analysis, muscles, _, f0 = case
    design = design_force(analysis, muscles, f0, 25.0, max_force_N=200.0, margin_N=2.5)
    every = np.arange(analysis.foot_jacobian.shape[2])
    slope = torque_shear_slope(analysis, muscles, design.muscles, every)
    d_tau = -np.swapaxes(analysis.foot_jacobian, 1, 2) * analysis.mirror[None, None, :]
    through_muscles = np.einsum("nid,ndc->nic", slope, d_tau)
    full = shear_jacobian(analysis, muscles, design.muscles)
    rot, axis, mirror = analysis.tibia_rotation, analysis.compression_axis, analysis.mirror
    across = np.eye(3) - np.outer(axis, axis)
    direct_part = -np.einsum("i,nik,kl,njl,j->nij", mirror, rot, across, rot, mirror)
    np.testing.assert_allclose(through_muscles + direct_part, full, atol=1e-9 * np.abs(full).max())


def test_torque_slope_against_central_differences(case) -> None:
    # an extra muscle torque at an exercised DOF is a change of the torques the muscles must
    # supply with the robot's force held; compared where the active set stays the same
    _, analysis, muscles, dofs, f0 = case
    design = design_force(analysis, muscles, f0, 25.0, max_force_N=200.0, margin_N=2.5)
    slope = torque_shear_slope(analysis, muscles, design.muscles, dofs)
    h = 1e-4
    for c, dof in enumerate(dofs):
        shears, free = [], []
        for sign in (1.0, -1.0):
            torques = analysis.torques_without_force.copy()
            torques[:, dof] += sign * h
            moved = dataclasses.replace(analysis, torques_without_force=torques)
            solution = solve_muscles(moved, muscles, design.f_ext)
            shears.append(shear_vector(moved, moved.knee_load(solution.forces, design.f_ext)))
            free.append((solution.excitation > 0.0) & (solution.excitation < 1.0))
        base = (design.muscles.excitation > 0.0) & (design.muscles.excitation < 1.0)
        same = np.all((free[0] == base) & (free[1] == base), axis=1)
        assert same.sum() >= analysis.n_frames // 2
        numeric = (shears[0] - shears[1]) / (2.0 * h)
        np.testing.assert_allclose(
            numeric[same], slope[same, :, c], atol=1e-4 * max(1.0, np.abs(slope).max())
        )


def test_margin_is_non_negative_and_linear_in_the_radius(case) -> None:
    _, analysis, muscles, dofs, f0 = case
    design = design_force(analysis, muscles, f0, 25.0, max_force_N=200.0, margin_N=2.5)
    one = torque_margin_N(analysis, design, muscles, dofs, 1.0)
    assert np.all(one >= 0.0) and one.max() > 0.0
    np.testing.assert_allclose(torque_margin_N(analysis, design, muscles, dofs, 0.6), 0.6 * one)
    assert not torque_margin_N(analysis, design, muscles, dofs, 0.0).any()


def test_zero_radius_is_the_plain_design(case) -> None:
    settings, analysis, muscles, _, f0 = case
    with_margin, margin = _design(case, 0.0)
    plain = design_force(
        analysis,
        muscles,
        f0,
        settings.limits.knee_shear_N,
        max_force_N=settings.robot.max_force_N,
        margin_N=settings.robot.shear_margin_N + settings.robot.online_margin_N,
        max_update_steps=settings.robot.max_update_steps,
        max_exact_steps=settings.robot.max_exact_steps,
    )
    assert not margin.any()
    np.testing.assert_array_equal(with_margin.f_ext, plain.f_ext)
    np.testing.assert_array_equal(with_margin.knee.shear_magnitude_N, plain.knee.shear_magnitude_N)
    np.testing.assert_array_equal(with_margin.feasible, plain.feasible)


def test_feasible_frames_keep_shear_plus_margin_below_the_target(case) -> None:
    settings, analysis, muscles, dofs, _ = case
    design, margin = _design(case, 0.5)
    target = (
        settings.limits.knee_shear_N
        - settings.robot.shear_margin_N
        - settings.robot.online_margin_N
    )
    assert design.feasible.any()
    np.testing.assert_allclose(margin, torque_margin_N(analysis, design, muscles, dofs, 0.5))
    kept = design.feasible
    assert np.all(design.knee.shear_magnitude_N[kept] + margin[kept] <= target + TOLERANCE_N)


def test_settings_default_is_off() -> None:
    assert Settings().robot.torque_margin_N_m == 0.0


def test_the_setting_reaches_the_plans_force_design(standard_model: rp.LegModel, case) -> None:
    # evaluate() with [robot] torque_margin_N_m designs the plan's force with the margin
    _, analysis, muscles, dofs, _ = case
    settings = settings_from_dict(QUICK | {"robot": {"torque_margin_N_m": 0.5}})
    design = evaluate(PLAN, standard_model, settings).design
    margin = torque_margin_N(analysis, design, muscles, dofs, 0.5)
    target = 25.0 - settings.robot.shear_margin_N - settings.robot.online_margin_N
    alone, _ = _design(case, 0.5)
    np.testing.assert_array_equal(design.f_ext, alone.f_ext)
    kept = design.feasible
    assert np.all(design.knee.shear_magnitude_N[kept] + margin[kept] <= target + TOLERANCE_N)
