"""The compiled single-frame solve of the online loop (``kernel.solve_frame``) on a frame whose
warm start stalls: it must settle the frame itself (no hand-over to a slower solver) at the
optimum, checked against the optimality conditions of the problem, not against the solver."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rehabplan.muscles import TOLERANCES, kernel

FIXTURE = Path(__file__).parent / "fixtures" / "stalled_frame.json"


@pytest.fixture(scope="module")
def frame() -> dict[str, np.ndarray]:
    data = json.loads(FIXTURE.read_text(encoding="utf-8"))
    return {key: np.array(value) for key, value in data.items() if key != "description"}


def marginal(frame: dict[str, np.ndarray], a: np.ndarray) -> np.ndarray:
    """Each group's marginal cost φ'(a) = quad a² + lin a + const."""
    return frame["const"] + a * (frame["lin"] + a * frame["quad"])


def solve(frame: dict[str, np.ndarray], lam: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    a = np.empty(frame["quad"].size)
    multipliers, _, status = kernel.solve_frame(
        frame["gen"], frame["target"], frame["quad"], frame["lin"], frame["const"],
        frame["lower"], frame["upper"], lam, TOLERANCES.tol, TOLERANCES.max_iter,
        TOLERANCES.stall, TOLERANCES.frame_retry_iter, TOLERANCES.kernel_parameters(),
        TOLERANCES.scale_floor, TOLERANCES.rounding, a,
    )  # fmt: skip
    return multipliers, a, status


@pytest.mark.parametrize("start", ["warm", "cold"])
def test_a_stalling_frame_is_solved_by_the_kernel_to_its_optimum(frame, start):
    lam = frame["warm"].copy() if start == "warm" else np.full(frame["target"].size, np.nan)
    multipliers, a, status = solve(frame, lam)
    assert status == kernel.CONVERGED
    # optimality (the problem is strictly convex, so this is its optimum): a group inside its
    # bounds has its marginal cost equal to its drive b_g·λ, one at its lower (upper) bound a
    # drive no higher (lower) than its marginal cost there; and the excitations give the torque
    drive = frame["gen"].T @ multipliers
    slack = 1e-9 * np.abs(drive).max()
    cost = marginal(frame, a)
    inside = (a > frame["lower"]) & (a < frame["upper"])
    np.testing.assert_allclose(cost[inside], drive[inside], rtol=0.0, atol=slack)
    assert np.all(drive[a <= frame["lower"]] <= cost[a <= frame["lower"]] + slack)
    assert np.all(drive[a >= frame["upper"]] >= cost[a >= frame["upper"]] - slack)
    scale = max(np.abs(frame["target"]).max(), TOLERANCES.scale_floor * np.abs(frame["gen"]).max())
    residual = np.abs(frame["target"] - frame["gen"] @ a).max()
    assert residual <= 1e-10 * scale
    assert np.all((a >= frame["lower"]) & (a <= frame["upper"]))


def test_warm_and_cold_starts_reach_the_same_optimum(frame):
    _, warm, _ = solve(frame, frame["warm"].copy())
    _, cold, _ = solve(frame, np.full(frame["target"].size, np.nan))
    np.testing.assert_allclose(warm, cold, rtol=0.0, atol=1e-9)
