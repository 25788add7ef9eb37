"""Tests of the muscles package: the compiled kernel against the NumPy reference solver, on
random and on recorded search frames, the reserve actuators and the tolerances record."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import reference_solver
from test_distribution import GROUPS, leg_problems

from rehabplan.muscles import TOLERANCES, distribute_forces
from rehabplan.muscles.reserves import RESERVE_AREA_M2_PER_N_M, Reserves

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


def test_tolerances_are_one_frozen_record() -> None:
    with pytest.raises(AttributeError):
        TOLERANCES.tol = 1e-6  # type: ignore[misc]
    assert len(TOLERANCES.kernel_parameters()) == 9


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
