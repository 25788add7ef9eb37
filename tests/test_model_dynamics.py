"""Inverse dynamics and kinematics of the leg: analytic cases and exact identities."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import random_states

import rehabplan as rp
from rehabplan.model.dynamics import generalised_inertial_forces, inverse_dynamics
from rehabplan.model.kinematics import body_motion
from rehabplan.model.schema import load_model_data


def _rot(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


J90 = np.array([[0.0, -1.0], [1.0, 0.0]])


@pytest.fixture(scope="module")
def fixed_knee_model() -> rp.LegModel:
    """The standard adult with a knee of fixed centre: hip flexion + knee flexion make a
    planar two-link pendulum with a closed-form equation of motion."""
    data = load_model_data()
    tx_knots, tx = data.knee_tx
    ty_knots, ty = data.knee_ty
    data = dataclasses.replace(
        data,
        knee_tx=(tx_knots, np.full_like(tx, -0.0045)),
        knee_ty=(ty_knots, np.full_like(ty, -0.3958)),
    )
    return rp.build_model(rp.Patient(1.75, 70.0), data=data)


def _two_link_torques(
    model: rp.LegModel, q1: float, q4: float, qd1: float, qd4: float, qdd1: float, qdd4: float
) -> np.ndarray:
    """Lagrange's equations of the planar two-link pendulum, written independently of rehabplan."""
    inertia, geo = model.scaled.inertia, model.scaled.geometry
    g = model.gravity[:2]
    t0 = geo.knee(np.zeros(1))[0, :2]
    a = inertia.com[0, :2]
    m1, m_t, m_f = inertia.mass
    c_t, c_f = inertia.com[1, :2], geo.ankle_centre[:2] + inertia.com[2, :2]
    m2 = m_t + m_f
    b = (m_t * c_t + m_f * c_f) / m2
    i1 = inertia.inertia[0, 2, 2] + m1 * a @ a
    # absolute angles: femur phi1 = q1, shank phi2 = q1 - q4
    p1, p2 = q1, q1 - q4
    pd1, pd2 = qd1, qd1 - qd4
    pdd1, pdd2 = qdd1, qdd1 - qdd4
    delta = p2 - p1
    h = t0 @ _rot(delta) @ b
    dh = t0 @ J90 @ _rot(delta) @ b
    m11 = i1 + m2 * t0 @ t0
    m22 = inertia.inertia[1, 2, 2] + inertia.inertia[2, 2, 2] + m_t * c_t @ c_t + m_f * c_f @ c_f
    dv1 = -m1 * g @ (J90 @ _rot(p1) @ a) - m2 * g @ (J90 @ _rot(p1) @ t0)
    dv2 = -m2 * g @ (J90 @ _rot(p2) @ b)
    big_q1 = m11 * pdd1 + m2 * h * pdd2 + m2 * dh * pd2**2 + dv1
    big_q2 = m22 * pdd2 + m2 * h * pdd1 - m2 * dh * pd1**2 + dv2
    return np.array([big_q1 + big_q2, -big_q2])


def test_two_link_pendulum_closed_form(fixed_knee_model: rp.LegModel) -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        q1, q4 = rng.uniform(0.0, 1.5), rng.uniform(0.0, 1.8)
        qd1, qd4, qdd1, qdd4 = rng.uniform(-3, 3, 4)
        q = np.zeros((1, 7))
        qd, qdd = np.zeros((1, 7)), np.zeros((1, 7))
        q[0, [0, 3]], qd[0, [0, 3]], qdd[0, [0, 3]] = (q1, q4), (qd1, qd4), (qdd1, qdd4)
        tau = fixed_knee_model.inverse_dynamics(q, qd, qdd)[0]
        expected = _two_link_torques(fixed_knee_model, q1, q4, qd1, qd4, qdd1, qdd4)
        np.testing.assert_allclose(tau[[0, 3]], expected, atol=1e-10)


def test_gravity_torques_are_the_potential_gradient(standard_model: rp.LegModel) -> None:
    q, _, _ = random_states(standard_model, 30, seed=2)
    zeros = np.zeros_like(q)
    tau = standard_model.inverse_dynamics(q, zeros, zeros)
    h = 1e-6
    grad = np.empty_like(q)
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        grad[:, j] = (
            standard_model.mechanical_energy(q + dq, zeros)
            - standard_model.mechanical_energy(q - dq, zeros)
        ) / (2 * h)
    np.testing.assert_allclose(tau, grad, atol=1e-7)


def test_power_balance_along_a_motion(standard_model: rp.LegModel) -> None:
    t = np.linspace(0.1, 1.9, 40)
    amp = np.array([0.6, 0.2, 0.2, 0.8, 0.3, 0.2, 0.2])
    mid = np.array([0.7, -0.05, 0.0, 0.7, -0.1, 0.05, 0.0])
    w = np.array([2.0, 3.0, 2.5, 3.5, 4.0, 3.0, 2.2])

    def motion(time: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        arg = np.outer(time, w)
        return mid + amp * np.sin(arg), amp * w * np.cos(arg), -amp * w**2 * np.sin(arg)

    q, qd, qdd = motion(t)
    tau = standard_model.inverse_dynamics(q, qd, qdd)
    h = 1e-5
    e_plus = standard_model.mechanical_energy(*motion(t + h)[:2])
    e_minus = standard_model.mechanical_energy(*motion(t - h)[:2])
    de_dt = (e_plus - e_minus) / (2 * h)
    power = np.einsum("ni,ni->n", tau, qd)
    np.testing.assert_allclose(power, de_dt, atol=1e-5 * np.abs(power).max())


@pytest.mark.parametrize("coriolis", [True, False])
def test_compiled_inverse_dynamics_is_the_numpy_composition(
    standard_model: rp.LegModel, coriolis: bool
) -> None:
    # the compiled per-frame sum against the vectorised kinematics it replaces (body motion,
    # centre-of-mass Jacobians, world inertias), on random states of every DOF
    q, qd, qdd = random_states(standard_model, 200, seed=11)
    pose = standard_model.pose(q)
    inertia = standard_model.scaled.inertia
    gravity = standard_model.gravity
    compiled = inverse_dynamics(pose, qd, qdd, inertia, gravity, coriolis=coriolis)
    motion = body_motion(pose, qd if coriolis else np.zeros_like(qd), qdd)
    reference = generalised_inertial_forces(pose, motion, inertia, gravity, gyroscopic=coriolis)
    np.testing.assert_allclose(compiled, reference, rtol=0, atol=1e-12 * np.abs(reference).max())


def test_mass_matrix_symmetric_positive_and_simplified_dynamics(
    standard_model: rp.LegModel,
) -> None:
    q, qd, qdd = random_states(standard_model, 10, seed=3)
    zeros = np.zeros_like(q)
    gravity = standard_model.inverse_dynamics(q, zeros, zeros)
    mass = np.stack(
        [
            standard_model.inverse_dynamics(q, zeros, np.tile(e, (10, 1))) - gravity
            for e in np.eye(7)
        ],
        axis=-1,
    )
    np.testing.assert_allclose(mass, np.swapaxes(mass, 1, 2), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(mass) > 0)
    simplified = standard_model.inverse_dynamics(q, qd, qdd, coriolis=False)
    np.testing.assert_allclose(simplified, np.einsum("nij,nj->ni", mass, qdd) + gravity, atol=1e-10)
    full = standard_model.inverse_dynamics(q, qd, qdd)
    assert np.abs(full - simplified).max() > 1e-3  # velocity terms are not negligible at 3 rad/s


def test_foot_jacobian_matches_finite_differences(standard_model: rp.LegModel) -> None:
    q, _, _ = random_states(standard_model, 20, seed=4)
    jac = standard_model.foot_jacobian(q)
    h = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        fd = (standard_model.foot_point(q + dq) - standard_model.foot_point(q - dq)) / (2 * h)
        np.testing.assert_allclose(jac[:, :, j], fd, atol=1e-8)


def test_external_force_enters_as_virtual_work(standard_model: rp.LegModel) -> None:
    q, qd, qdd = random_states(standard_model, 15, seed=5)
    force = np.random.default_rng(5).normal(0.0, 50.0, size=(15, 3))
    delta = standard_model.inverse_dynamics(
        q, qd, qdd, f_ext=force
    ) - standard_model.inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(
        delta, -np.einsum("nij,ni->nj", standard_model.foot_jacobian(q), force), atol=1e-10
    )


def test_supine_holding_torques_for_the_straight_leg(standard_model: rp.LegModel) -> None:
    # Leg straight on the bed, held still: the hip must flex with the whole leg's weight moment
    # (≈ 12.6 kg × 9.81 × 0.36 m ≈ 44 N·m, model-data §5.3) and the knee extend with the
    # shank+foot moment (≈ 10 N·m).
    zeros = np.zeros((1, 7))
    tau = standard_model.inverse_dynamics(zeros, zeros, zeros)[0]
    assert tau[0] == pytest.approx(44.0, rel=0.08)
    assert tau[3] == pytest.approx(-9.9, rel=0.08)


def test_left_leg_is_the_mirror_image() -> None:
    right = rp.build_model(rp.Patient(1.75, 70.0, side="right"))
    left = rp.build_model(rp.Patient(1.75, 70.0, side="left"))
    q, qd, qdd = random_states(right, 10, seed=6)
    force = np.random.default_rng(6).normal(0.0, 30.0, size=(10, 3))
    flip = np.array([1.0, 1.0, -1.0])
    np.testing.assert_allclose(left.foot_point(q), right.foot_point(q) * flip, atol=1e-14)
    np.testing.assert_allclose(
        left.inverse_dynamics(q, qd, qdd, f_ext=force * flip),
        right.inverse_dynamics(q, qd, qdd, f_ext=force),
        atol=1e-10,
    )
    np.testing.assert_allclose(left.moment_arms(q), right.moment_arms(q), atol=1e-14)


@pytest.mark.parametrize(
    ("q", "message"),
    [
        (np.full((2, 7), np.nan), "non-finite"),
        (np.zeros((2, 6)), r"shape \(N, 7\)"),
        (np.zeros(7), r"shape \(N, 7\)"),
        (np.array([[0, 0, 0, 2.5, 0, 0, 0.0]]), "knee_flexion"),
        (np.array([[-1.0, 0, 0, 0, 0, 0, 0.0]]), "hip_flexion"),
    ],
)
def test_bad_states_are_refused(standard_model: rp.LegModel, q: np.ndarray, message: str) -> None:
    with pytest.raises(rp.ConfigError, match=message):
        standard_model.inverse_dynamics(q, np.zeros_like(q), np.zeros_like(q))


def test_bad_force_and_velocity_shapes(standard_model: rp.LegModel) -> None:
    q = np.zeros((3, 7))
    with pytest.raises(rp.ConfigError, match="qd"):
        standard_model.inverse_dynamics(q, np.zeros((2, 7)), q)
    with pytest.raises(rp.ConfigError, match="f_ext"):
        standard_model.inverse_dynamics(q, q, q, f_ext=np.zeros((3, 2)))
    with pytest.raises(rp.ConfigError, match="gravity"):
        rp.build_model(rp.Patient(1.75, 70.0), gravity=[0.0, np.inf, 0.0])
