"""Muscle geometry (lengths, moment arms), Hill force bounds and passive joint moments."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_states
from hypothesis import given, settings
from hypothesis import strategies as st

import rehabplan as rp
from rehabplan.model import hill
from rehabplan.units import DEG


def _away_from_switches(model: rp.LegModel, q: np.ndarray, margin: float) -> np.ndarray:
    paths = model.scaled.geometry.paths
    keep = np.ones(q.shape[0], dtype=bool)
    for dof, sign, (low, high) in zip(paths.cond_dof, paths.cond_sign, paths.cond_range):
        if dof >= 0:
            coord = sign * q[:, dof]
            keep &= (np.abs(coord - low) > margin) & (np.abs(coord - high) > margin)
    return q[keep]


def test_model_structure(standard_model: rp.LegModel) -> None:
    assert len(standard_model.muscle_names) == 27
    assert len(standard_model.group_names) == 19
    planes = standard_model.data.group_planes
    assert planes.count("sagittal") == 9 and planes.count("rotation") == 10
    assert sorted(set(standard_model.group_of)) == list(range(19))
    assert standard_model.dof_names[3] == "knee_flexion"
    assert np.all(standard_model.pcsa > 0)


def test_moment_arms_are_minus_length_derivatives(standard_model: rp.LegModel) -> None:
    q, _, _ = random_states(standard_model, 80, seed=11)
    q = _away_from_switches(standard_model, q, margin=2 * DEG)
    arms = standard_model.moment_arms(q)
    h = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        fd = -(standard_model.muscle_lengths(q + dq) - standard_model.muscle_lengths(q - dq)) / (
            2 * h
        )
        np.testing.assert_allclose(arms[:, j], fd, atol=1e-8)


def test_vasti_knee_moment_arm_follows_the_published_curve(standard_model: rp.LegModel) -> None:
    # model-data.md §3.2: vastus intermedius knee-extension moment arm of the generic model,
    # 0.049 m at extension falling to 0.021 m at 120°; ours is scaled (tibia ×1.03).
    flexion = np.array([0, 30, 60, 90, 120]) * DEG
    published = np.array([0.049, 0.045, 0.037, 0.027, 0.021])
    q = np.zeros((5, 7))
    q[:, 3] = flexion
    i = standard_model.muscle_names.index("vas_int")
    extension_arm = -standard_model.moment_arms(q)[:, 3, i]
    np.testing.assert_allclose(
        extension_arm, published * standard_model.scaled.geometry.scale["tibia"], rtol=0.15
    )
    assert np.all(np.diff(extension_arm[1:]) < 0)


def test_muscle_actions_have_anatomical_signs(standard_model: rp.LegModel) -> None:
    q = np.zeros((1, 7))
    q[0, [0, 3]] = 30 * DEG, 30 * DEG
    arms = standard_model.moment_arms(q)[0]
    name = standard_model.muscle_names.index
    assert arms[0, name("iliacus")] > 0.02  # hip flexor
    assert arms[0, name("glut_max2")] < -0.02  # hip extensor
    assert arms[3, name("vas_lat")] < -0.03  # knee extensor
    assert arms[3, name("bifemsh")] > 0.01  # knee flexor
    assert arms[4, name("tib_ant")] > 0.02  # dorsiflexor
    assert arms[4, name("soleus")] < -0.03  # plantarflexor
    assert arms[5, name("tib_post")] > 0.0 > arms[5, name("per_long")]  # invertor vs evertor
    assert arms[1, name("add_mag2")] > 0.01 and arms[1, name("glut_med2")] < -0.01


def test_force_bounds_are_ordered_and_honest(standard_model: rp.LegModel) -> None:
    q, qd, _ = random_states(standard_model, 200, seed=12)
    f_min, f_max = standard_model.force_bounds(q, qd)
    assert np.all(f_min >= 0) and np.all(f_max >= f_min)
    assert np.all(np.isfinite(f_max))
    f0 = standard_model.max_isometric_force
    assert np.all(f_max - f_min <= f0 * hill.F_LEN + 1e-9)


def test_hill_curves_at_their_anchor_points() -> None:
    one = np.ones(1)
    assert hill.active_force_length(one)[0] == 1.0
    assert hill.passive_force_length(one)[0] == 0.0
    assert hill.passive_force_length(one * (1 + hill.STRAIN_AT_F0))[0] == pytest.approx(1.0)
    assert hill.force_velocity(np.zeros(1))[0] == pytest.approx(1.0)
    assert hill.force_velocity(-one)[0] == 0.0
    assert hill.force_velocity(np.array([1e6]))[0] == pytest.approx(hill.F_LEN, rel=1e-4)
    # Hill's hyperbola at a = 1: (1 + v)/(1 - v/Af)
    assert hill.force_velocity(np.array([-0.5]))[0] == pytest.approx(0.5 / (1 + 0.5 / hill.A_F))


@settings(max_examples=60, deadline=None)
@given(st.floats(-1.5, 3.0), st.floats(-1.5, 3.0))
def test_force_velocity_is_monotone(v1: float, v2: float) -> None:
    f1, f2 = hill.force_velocity(np.array([v1, v2]))
    assert (f1 - f2) * (v1 - v2) >= -1e-12


def test_isometric_force_at_optimal_length() -> None:
    params = hill.MuscleParameters(
        f0=np.array([1000.0]),
        l_opt=np.array([0.1]),
        l_ts=np.array([0.2]),
        pennation=np.array([0.3]),
    )
    # fibre at l_opt: along-tendon projection l_opt cos(alpha0)
    length = np.array([[0.2 + 0.1 * np.cos(0.3)]])
    f_min, f_max = hill.force_bounds(params, length, np.zeros((1, 1)))
    assert f_min[0, 0] == pytest.approx(0.0)
    assert f_max[0, 0] == pytest.approx(1000.0 * np.cos(0.3))


@pytest.mark.parametrize(
    ("dof", "angle_deg", "expected"),
    [
        # model-data.md §4.2 examples, OpenSim sign (knee extension +) turned into ours
        (3, 0.0, 0.074),
        (3, -5.0, 1.43),
        (3, 120.0, -0.35),
        (0, 110.0, -4.25),
    ],
)
def test_passive_joint_limit_moments(
    standard_model: rp.LegModel, dof: int, angle_deg: float, expected: float
) -> None:
    q = np.zeros((1, 7))
    q[0, dof] = angle_deg * DEG
    assert standard_model.passive_moments(q, np.zeros_like(q))[0, dof] == pytest.approx(
        expected, abs=0.02
    )


def test_passive_damping_opposes_motion(standard_model: rp.LegModel) -> None:
    q = np.zeros((1, 7))
    qd = np.full((1, 7), 2.0)
    delta = standard_model.passive_moments(q, qd) - standard_model.passive_moments(
        q, np.zeros_like(q)
    )
    np.testing.assert_allclose(delta, -0.002, atol=1e-12)


@pytest.mark.parametrize("side", ["right", "left"])
def test_compiled_path_geometry_equals_the_numpy_formulas(side: str) -> None:
    """Lengths, moment arms and the pull directions of the compiled kernels are the plain NumPy
    formulas' (``tests/reference_paths.py``) to rounding, at random states over the whole range
    of motion (conditional via points on and off)."""
    import reference_paths

    from rehabplan.model.geometry import lengths_and_moment_arms, path_state
    from rehabplan.model.reactions import DISTAL_BODIES, pull_directions

    model = rp.build_model(rp.Patient(1.62, 58.0, sex="female", side=side))
    q, _, _ = random_states(model, 500, seed=5)
    paths, pose = model.scaled.geometry.paths, model.pose(q)
    state = path_state(paths, pose, q)
    lengths, arms = lengths_and_moment_arms(paths, state, pose)
    ref_lengths, ref_arms = reference_paths.lengths_and_moment_arms(paths, state, pose)
    assert np.ptp(state.active.sum(axis=1)) > 0  # some via points switch over these states
    np.testing.assert_allclose(lengths, ref_lengths, rtol=0, atol=1e-14)  # m
    np.testing.assert_allclose(arms, ref_arms, rtol=0, atol=1e-14)  # m
    for bodies in DISTAL_BODIES.values():
        np.testing.assert_allclose(
            pull_directions(paths, state, bodies),
            reference_paths.pull_directions(paths, state, bodies),
            rtol=0,
            atol=1e-13,
        )
