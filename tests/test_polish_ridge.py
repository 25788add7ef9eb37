"""Tests of the COBYQA ridge polish on problems whose optimum lies where constraints meet."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from rehabplan.errors import ConfigError
from rehabplan.search import Evaluated
from rehabplan.search.polish import CompassPolish, polish
from rehabplan.search.ridge import RidgePolish, ridge_polish


@dataclass
class Polytope:
    """E = w · x on the box [0, 1]^n subject to A x <= b (a linear programme).

    Its optimum is a vertex where several constraints meet, the shape of the design's optimum
    (shear, robot force and reserve torque at their limits); margins are ``b - A x``.
    """

    w: np.ndarray
    A: np.ndarray
    b: np.ndarray
    calls: list[int] = field(default_factory=list)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"x{i}" for i in range(len(self.w)))

    @property
    def lower(self) -> np.ndarray:
        return np.zeros(len(self.w))

    @property
    def upper(self) -> np.ndarray:
        return np.ones(len(self.w))

    def margins(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calls.append(len(X))
        return X @ self.w, self.b - X @ self.A.T

    def evaluate(self, X: np.ndarray) -> Evaluated:
        fitness, margins = self.margins(X)
        return Evaluated(fitness, np.maximum(-margins, 0.0).sum(axis=1))

    def optimum(self) -> float:
        lp = linprog(-self.w, A_ub=self.A, b_ub=self.b, bounds=[(0.0, 1.0)] * len(self.w))
        assert lp.success
        return float(-lp.fun)


def wedge() -> Polytope:
    """Maximise x0 + x1 + x2 subject to x0 + 2 x1 + x2 <= 1.2 and 2 x0 + x1 + x2 <= 1.2."""
    return Polytope(
        w=np.ones(3), A=np.array([[1.0, 2.0, 1.0], [2.0, 1.0, 1.0]]), b=np.array([1.2, 1.2])
    )


def test_ridge_polish_climbs_the_ridge_where_the_compass_stops() -> None:
    problem = wedge()
    start = np.array([0.1, 0.1, 0.1])
    start_e = float(problem.margins(start[None, :])[0][0])
    compass = polish(problem, start, start_e, CompassPolish(0.05, 1e-4, 10_000))
    ridge = ridge_polish(problem, start, start_e, RidgePolish(0.05, 1e-6, 2_000))
    best = problem.optimum()
    assert compass.converged and compass.fitness < best - 0.05  # stuck on the ridge
    assert ridge.fitness == pytest.approx(best, abs=1e-4)
    assert np.all(problem.margins(ridge.x[None, :])[1] >= 0.0)


@settings(max_examples=25, deadline=None)
@given(
    w=st.lists(st.floats(0.1, 2.0), min_size=4, max_size=4),
    a=st.lists(st.floats(0.1, 2.0), min_size=8, max_size=8),
    start=st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4),
)
def test_ridge_polish_never_lowers_e_and_never_leaves_the_feasible_set(
    w: list[float], a: list[float], start: list[float]
) -> None:
    A = np.array(a).reshape(2, 4)
    x0 = 0.2 * np.array(start)  # A x0 <= 0.2 · 8 = 1.6 <= b: feasible
    problem = Polytope(w=np.array(w), A=A, b=np.array([1.6, 1.6]))
    e0 = float(problem.margins(x0[None, :])[0][0])
    result = ridge_polish(problem, x0, e0, RidgePolish(0.05, 1e-6, 3_000))
    fitness, margins = problem.margins(result.x[None, :])
    assert np.all(margins >= 0.0) and np.all(result.x >= 0.0) and np.all(result.x <= 1.0)
    assert result.fitness == float(fitness[0]) >= e0
    es = [e for _, e in result.improvements]
    assert es == sorted(es) and result.fitness <= problem.optimum() + 1e-9


def test_ridge_polish_is_a_function_of_its_start() -> None:
    runs = [
        ridge_polish(wedge(), np.array([0.2, 0.1, 0.0]), 0.3, RidgePolish(0.1, 1e-4, 500))
        for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0].x, runs[1].x)
    assert runs[0].improvements == runs[1].improvements


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"initial_radius": 0.0}, "initial_radius"),
        ({"initial_radius": 0.1, "final_radius": 0.2}, "final_radius"),
        ({"max_evaluations": 0}, "max_evaluations"),
    ],
)
def test_ridge_polish_settings_are_validated(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        RidgePolish(**kwargs)
