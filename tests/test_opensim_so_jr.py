"""Static optimisation and the knee reaction against OpenSim 4.6's StaticOptimization and JointReaction.

The fixture (``tests/fixtures/opensim_so_jr_reference.npz``) was written by
``scripts/make_opensim_so_jr_fixtures.py`` (``make fixtures``) on the replica of the standard
adult's leg: a 21-frame hip/knee motion with the five other DOFs held, a constant robot force
at the toe; OpenSim's SO (Σ a³, f = a F0, 0 ≤ a ≤ 1, all seven DOFs balanced) and its
JointReaction (knee, on the tibia, tibia frame) for three force sets.  No OpenSim is run here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import rehabplan as rp
from rehabplan.model.geometry import path_state
from rehabplan.model.kinematics import TIBIA
from rehabplan.model.reactions import DISTAL_BODIES, pull_directions
from rehabplan.muscles.distribution import distribute_forces

FIXTURE = Path(__file__).parent / "fixtures" / "opensim_so_jr_reference.npz"
ACTIVATION_TOL = 2e-3  # OpenSim notes: SO activations at convergence 1e-8
FORCE_TOL_N = 1e-2  # OpenSim's torque residual (≤ 3e-6 N·m) × ~100 N per N·m, with a wide margin
REACTION_TOL_N = 1e-4
NO_QUADRICEPS, SO_SET, RANDOM_SET = 1, 0, 2


@pytest.fixture(scope="module")
def reference() -> tuple[dict[str, np.ndarray], rp.LegModel]:
    if not FIXTURE.exists():
        pytest.fail(f"{FIXTURE} is missing: regenerate it with `make fixtures`")
    with np.load(FIXTURE) as npz:
        data = {k: npz[k] for k in npz.files}
    height, mass = data["patient"]
    model = rp.build_model(
        rp.Patient(float(height), float(mass), str(data["sex"]), str(data["side"]))
    )
    if str(data["model_sha256"]) != model.data.sha256:
        pytest.fail(
            f"{FIXTURE.name} was made from model file sha256 {str(data['model_sha256'])[:12]}…, the packaged file is "
            f"{model.data.sha256[:12]}…: regenerate it with `make fixtures`"
        )
    return data, model


@pytest.fixture(scope="module")
def ours(reference: tuple[dict[str, np.ndarray], rp.LegModel]):
    data, model = reference
    return distribute_forces(data["moment_arms"], data["tau"], model.pcsa, np.zeros(27), data["f0"])


def test_fixture_is_a_valid_reference(reference: tuple[dict[str, np.ndarray], rp.LegModel]) -> None:
    data, model = reference
    n = data["q"].shape[0]
    assert n >= 20 and data["so_forces"].shape == (n, 27) and data["jr_reaction"].shape == (3, n, 3)
    assert list(data["force_sets"]) == [
        "static_optimization",
        "static_optimization_without_quadriceps",
        "fixed_random",
    ]
    # OpenSim's own consistency: SO's spline target accelerations and JointReaction's forward
    # dynamics (with the reserves) reproduce the exact q̈; the tool equals the Python API
    assert float(data["check_spline_qdd_error"]) < 1e-9
    assert float(data["check_forward_qdd_error"]) < 1e-8
    assert float(data["check_tool_vs_api_reaction"]) < 1e-9
    # the problem both solve: equal specific tension, so min Σ a³ ≡ min Σ (f/PCSA)³
    np.testing.assert_allclose(data["f0"], model.max_isometric_force, rtol=1e-12)
    stress = data["f0"] / model.pcsa
    np.testing.assert_allclose(stress, stress[0], rtol=1e-12)
    # a real motion with a robot force: hip and knee move and accelerate, the force is non-zero
    assert np.ptp(data["q"][:, [0, 3]], axis=0).min() > np.radians(10.0)
    assert np.abs(data["qd"]).max() > 0.3 and np.abs(data["qdd"]).max() > 0.5
    assert np.all(np.linalg.norm(data["f_ext"], axis=1) > 10.0)
    # OpenSim's inputs are rehabplan's model (validated in test_opensim_reference.py)
    np.testing.assert_allclose(model.moment_arms(data["q"]), data["moment_arms"], rtol=0, atol=1e-9)
    tau = model.inverse_dynamics(data["q"], data["qd"], data["qdd"], data["f_ext"])
    np.testing.assert_allclose(tau, data["tau"], rtol=0, atol=1e-9)


def test_static_optimization_matches_opensim(
    reference: tuple[dict[str, np.ndarray], rp.LegModel], ours
) -> None:
    data, model = reference
    assert ours.feasible.all()
    assert np.abs(ours.residual_torque).max() < 1e-9
    # many actuators are active, several near zero: the lower bound 0 is exercised
    active = data["so_activations"] > 1e-3
    assert 8 <= active.sum(axis=1).min() and (~active).sum(axis=1).min() >= 5
    activation = ours.forces / data["f0"]
    np.testing.assert_allclose(activation, data["so_activations"], rtol=0, atol=ACTIVATION_TOL)
    np.testing.assert_allclose(ours.forces, data["so_forces"], rtol=0, atol=FORCE_TOL_N)
    print(
        f"SO vs OpenSim: max |Δf| {np.abs(ours.forces - data['so_forces']).max():.2e} N, "
        f"max |Δa| {np.abs(activation - data['so_activations']).max():.2e}"
    )


def test_objective_not_above_opensims(
    reference: tuple[dict[str, np.ndarray], rp.LegModel], ours
) -> None:
    # OpenSim meets the torques only to its residual r = τ − R f_OpenSim (≈ 3e-6 N·m), so its
    # Σ a³ may lie below the exact optimum, by at most λ·r to first order.  Convexity gives the
    # exact bound J(f*) ≤ J(f) + λ·(τ − R f) for every f in the box (λ our multipliers).
    data, model = reference
    f_osim = np.clip(data["so_forces"], 0.0, data["f0"])
    j_osim = ((f_osim / model.pcsa) ** 3).sum(axis=1)
    r = data["tau"] - np.einsum("nij,nj->ni", data["moment_arms"], f_osim)
    np.testing.assert_allclose(r, data["so_residual"], rtol=0, atol=1e-9)
    bound = j_osim + np.einsum("ni,ni->n", ours.multipliers, r)
    assert np.all(ours.objective <= bound + 1e-12 * ours.objective)
    relative = ours.objective / j_osim - 1.0
    assert np.abs(relative).max() < 1e-5
    print(f"objective (ours / OpenSim − 1): {relative.min():.2e} … {relative.max():.2e}")


def test_same_solution_from_rehabplans_own_inputs(
    reference: tuple[dict[str, np.ndarray], rp.LegModel], ours
) -> None:
    data, model = reference
    tau = model.inverse_dynamics(data["q"], data["qd"], data["qdd"], data["f_ext"])
    again = distribute_forces(
        model.moment_arms(data["q"]), tau, model.pcsa, np.zeros(27), model.max_isometric_force
    )
    np.testing.assert_allclose(again.forces, ours.forces, rtol=0, atol=1e-6)


def _path_pull_on_tibia(model: rp.LegModel, q: np.ndarray) -> np.ndarray:
    """(N, 27, 3) pull of a unit tension on tibia + foot along the actuator paths (tibia
    frame), with no patellar-tendon substitution: what the replica's paths apply."""
    paths = model.scaled.geometry.paths
    pose = model.pose(q)
    pull = pull_directions(paths, path_state(paths, pose, q), DISTAL_BODIES["knee"])
    return np.einsum("nji,nmj->nmi", pose.rot[:, TIBIA], pull)


def test_knee_reaction_matches_joint_reaction_without_quadriceps(
    reference: tuple[dict[str, np.ndarray], rp.LegModel],
) -> None:
    data, model = reference
    forces = data["jr_forces"][NO_QUADRICEPS]
    assert np.all(forces[:, model.quadriceps] == 0.0) and forces.sum(axis=1).min() > 1000.0
    load = model.knee_load(data["q"], data["qd"], data["qdd"], forces, data["f_ext"])
    np.testing.assert_allclose(
        load.force_N, data["jr_reaction"][NO_QUADRICEPS], rtol=0, atol=REACTION_TOL_N
    )
    reaction = model.joint_reaction(
        "knee", data["q"], data["qd"], data["qdd"], forces, data["f_ext"]
    )
    tibia = np.einsum("nji,nj->ni", model.pose(data["q"]).rot[:, TIBIA], reaction)
    np.testing.assert_allclose(
        tibia, data["jr_reaction"][NO_QUADRICEPS], rtol=0, atol=REACTION_TOL_N
    )
    # the robot force matters: without it the reaction is tens of newtons off
    bare = model.knee_load(data["q"], data["qd"], data["qdd"], forces)
    assert np.abs(bare.force_N - data["jr_reaction"][NO_QUADRICEPS]).max() > 10.0
    print(
        f"JR without quadriceps: max |Δ| {np.abs(load.force_N - data['jr_reaction'][NO_QUADRICEPS]).max():.2e} N"
    )


@pytest.mark.parametrize("which", [SO_SET, RANDOM_SET])
def test_quadriceps_difference_is_exactly_the_tendon_model(
    reference: tuple[dict[str, np.ndarray], rp.LegModel], which: int
) -> None:
    # The replica's quadriceps end at Delp's moving tibial point, so OpenSim pulls the tibia
    # along the last path segment (the quadriceps line); rehabplan pulls it along the patellar
    # tendon.  With the path pull put back, rehabplan's Newton balance equals JointReaction.
    data, model = reference
    forces = data["jr_forces"][which]
    quad = model.quadriceps
    assert forces[:, quad].max() > 50.0
    load = model.knee_load(data["q"], data["qd"], data["qdd"], forces, data["f_ext"])
    tendon = model.knee_load(
        data["q"],
        data["qd"],
        data["qdd"],
        np.where(quad, forces, 0.0),
        np.zeros_like(data["f_ext"]),
    )
    base = model.knee_load(
        data["q"], data["qd"], data["qdd"], np.zeros_like(forces), np.zeros_like(data["f_ext"])
    )
    tendon_part = tendon.force_N - base.force_N  # − Σ_quad f (patellar tendon pull)
    path_part = -np.einsum(
        "nm,nmi->ni", np.where(quad, forces, 0.0), _path_pull_on_tibia(model, data["q"])
    )
    np.testing.assert_allclose(
        load.force_N - tendon_part + path_part,
        data["jr_reaction"][which],
        rtol=0,
        atol=REACTION_TOL_N,
    )
    gap = np.linalg.norm(load.force_N - data["jr_reaction"][which], axis=1)
    assert gap.max() > 10.0  # a real, documented modelling difference, not rounding
    shear_osim = np.linalg.norm(data["jr_reaction"][which][:, [0, 2]], axis=1)
    print(
        f"set {data['force_sets'][which]}: quadriceps up to {forces[:, quad].sum(axis=1).max():.0f} N; "
        f"|reaction rehabplan − OpenSim| up to {gap.max():.1f} N; peak shear rehabplan "
        f"{load.shear_magnitude_N.max():.1f} N, OpenSim (replica's quadriceps line) {shear_osim.max():.1f} N"
    )
