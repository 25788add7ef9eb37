"""rehabplan against an independent OpenSim 4.6 replica of the scaled leg.

The fixtures (``tests/fixtures/opensim_*.npz``) were written by
``scripts/make_opensim_fixtures.py`` (``make fixtures``): OpenSim's inverse-dynamics torques,
path lengths and moment arms at random states, with an external force at the foot point on half
of the frames.  These tests need no OpenSim; only the test marked ``opensim`` runs it, to prove
that the exported ``.osim`` file loads and reproduces the model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import rehabplan as rp

FIXTURES = Path(__file__).parent / "fixtures"
FILES = ("opensim_leg_reference.npz", "opensim_leg_reference_female_left.npz")
TORQUE_TOL = 1e-6  # N·m
LENGTH_TOL = 1e-6  # m (lengths and moment arms)


def _load(name: str) -> tuple[dict[str, np.ndarray], rp.LegModel]:
    path = FIXTURES / name
    if not path.exists():
        pytest.fail(f"{path} is missing: regenerate it with `make fixtures`")
    with np.load(path) as npz:
        data = {k: npz[k] for k in npz.files}
    height, mass = data["patient"]
    patient = rp.Patient(float(height), float(mass), str(data["sex"]), str(data["side"]))
    return data, rp.build_model(patient)


def _differences(data: dict[str, np.ndarray], model: rp.LegModel) -> dict[str, float]:
    tau = model.inverse_dynamics(data["q"], data["qd"], data["qdd"], data["f_ext"])
    lengths, arms = model.muscle_geometry(data["q"])
    return {
        "tau": float(np.abs(tau - data["tau"]).max()),
        "lengths": float(np.abs(lengths - data["lengths"]).max()),
        "moment_arms": float(np.abs(arms - data["moment_arms"]).max()),
    }


@pytest.fixture(scope="module", params=FILES)
def reference(request: pytest.FixtureRequest) -> tuple[dict[str, np.ndarray], rp.LegModel]:
    data, model = _load(request.param)
    if str(data["model_sha256"]) != model.data.sha256:
        diffs = ", ".join(f"{k} {v:.1e}" for k, v in _differences(data, model).items())
        pytest.fail(
            f"{request.param} was made from model file sha256 {str(data['model_sha256'])[:12]}…, the packaged "
            f"file is {model.data.sha256[:12]}…: regenerate the fixtures with `make fixtures` "
            f"(current max differences: {diffs})"
        )
    return data, model


def test_fixture_contents(reference: tuple[dict[str, np.ndarray], rp.LegModel]) -> None:
    data, model = reference
    n = data["q"].shape[0]
    assert n >= 50
    assert data["tau"].shape == (n, 7) and data["lengths"].shape == (n, 27)
    assert data["moment_arms"].shape == (n, 7, 27) and data["f_ext"].shape == (n, 3)
    with_force = np.any(data["f_ext"] != 0.0, axis=1)
    assert 0 < with_force.sum() < n
    low, high = model.dof_ranges.T
    assert np.all((data["q"] >= low) & (data["q"] <= high))


def test_inverse_dynamics_matches_opensim(
    reference: tuple[dict[str, np.ndarray], rp.LegModel],
) -> None:
    data, model = reference
    tau = model.inverse_dynamics(data["q"], data["qd"], data["qdd"], data["f_ext"])
    np.testing.assert_allclose(tau, data["tau"], rtol=0, atol=TORQUE_TOL)


def test_no_coriolis_option_matches_opensim_at_zero_speed(
    reference: tuple[dict[str, np.ndarray], rp.LegModel],
) -> None:
    data, model = reference
    tau = model.inverse_dynamics(data["q"], data["qd"], data["qdd"], data["f_ext"], coriolis=False)
    np.testing.assert_allclose(tau, data["tau_qd0"], rtol=0, atol=TORQUE_TOL)


def test_external_force_part_matches_opensim(
    reference: tuple[dict[str, np.ndarray], rp.LegModel],
) -> None:
    # the torques of frames with a force differ from those without by -J^T F; test it separately
    data, model = reference
    on = np.any(data["f_ext"] != 0.0, axis=1)
    q, qd, qdd, f = (data[k][on] for k in ("q", "qd", "qdd", "f_ext"))
    free = model.inverse_dynamics(q, qd, qdd)
    jt_f = np.einsum("nij,ni->nj", model.foot_jacobian(q), f)
    np.testing.assert_allclose(free - jt_f, data["tau"][on], rtol=0, atol=TORQUE_TOL)


def test_lengths_match_opensim(reference: tuple[dict[str, np.ndarray], rp.LegModel]) -> None:
    data, model = reference
    np.testing.assert_allclose(
        model.muscle_lengths(data["q"]), data["lengths"], rtol=0, atol=LENGTH_TOL
    )


def test_moment_arms_match_opensim(reference: tuple[dict[str, np.ndarray], rp.LegModel]) -> None:
    data, model = reference
    np.testing.assert_allclose(
        model.moment_arms(data["q"]), data["moment_arms"], rtol=0, atol=LENGTH_TOL
    )


@pytest.mark.opensim
def test_exported_osim_loads_and_matches(tmp_path: Path, standard_model: rp.LegModel) -> None:
    opensim = pytest.importorskip("opensim")
    opensim.Logger.removeFileSink()
    from rehabplan.export.osim_model import write_osim
    from rehabplan.export.osim_reference import OsimEvaluator, foot_point_in_foot

    path = tmp_path / "leg.osim"
    write_osim(standard_model, path)
    loaded = opensim.Model(str(path))
    ev = OsimEvaluator(loaded, foot_point_in_foot(standard_model))  # runs initSystem
    assert loaded.getNumBodies() == 3 and loaded.getNumCoordinates() == 7
    assert loaded.getForceSet().getSize() == 27
    names = [loaded.getCoordinateSet().get(i).getName() for i in range(7)]
    assert tuple(names) == standard_model.dof_names

    data, _ = _load(FILES[0])
    for k in range(0, data["q"].shape[0], 15):
        lengths, arms = ev.lengths_and_moment_arms(data["q"][k])
        np.testing.assert_allclose(lengths, data["lengths"][k], rtol=0, atol=1e-9)
        np.testing.assert_allclose(arms, data["moment_arms"][k], rtol=0, atol=1e-9)
        tau = ev.inverse_dynamics(data["q"][k], data["qd"][k], data["qdd"][k], data["f_ext"][k])
        np.testing.assert_allclose(tau, data["tau"][k], rtol=0, atol=1e-8)


@pytest.mark.opensim
def test_refined_simm_spline_equals_natural_spline(standard_model: rp.LegModel) -> None:
    # OpenSim has no natural cubic spline; the replica's refined SimmSpline must equal it
    opensim = pytest.importorskip("opensim")
    from rehabplan.export.osim_model import simm_spline_of_flexion

    knee = standard_model.scaled.geometry.knee
    low, high = standard_model.dof_ranges[3]
    flexion = np.linspace(low, high, 397)
    for component in (knee.x, knee.y):
        f = simm_spline_of_flexion(component)
        for order in range(3):
            if order == 0:
                got = [f.calcValue(opensim.Vector(1, float(x))) for x in flexion]
            else:
                got = [
                    f.calcDerivative(opensim.StdVectorInt([0] * order), opensim.Vector(1, float(x)))
                    for x in flexion
                ]
            want = (-1.0) ** order * component(-flexion, order)  # d/d(flexion) = -d/d(theta)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
