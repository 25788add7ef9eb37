"""The perturbation sweep: every perturbation scenario over a set of seeds on one program, and
each run's verdict against issue 18's criteria (back to tracking, the commanded shear within
the limit while moving, the simulated leg's own shear within the limit plus a tolerance
outside the disturbance).  The seed-sweep test and ``benchmarks/bench_online_sweep.py`` share
it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from rehabplan.online.corrector import Corrector
from rehabplan.online.knee_model import KneeShearModel
from rehabplan.online.knee_table import KneeTable
from rehabplan.online.patient_sim import SimulationLog, simulate
from rehabplan.online.records import STOPPING, State
from rehabplan.online.scenarios import SCENARIOS, Kind, make_scenario
from rehabplan.online.settings import OnlineSettings, SimulationSettings
from rehabplan.program import DesignedProgram

PERTURBATIONS = tuple(n for n in SCENARIOS if make_scenario(n, 1.0).kind is Kind.PERTURBATION)
"""The scenarios after which the corrector should return to the program."""
LEAD_S = 0.05
"""A run starts this long before the disturbance's onset (s)."""
SETTLE_S = 1.5
"""A run goes on this long after the longest disturbance ends, for the rejoin (s)."""
SPRING_BACK_S = 0.4
"""Time after a disturbance ends while the leg, pushed off the blend it follows, springs back
to it (s): the simulated shear may still exceed the limit then (up to ~40 N after a sudden
flexion), not counted as settled."""
ACTUAL_TOLERANCE_N = 2.0
"""How far over the limit the simulated leg's own knee shear may go outside a disturbance (N):
the leg lags the commanded state, and the tabulated model's own error."""


def settled_steps(log: SimulationLog, spring_back_s: float = SPRING_BACK_S) -> np.ndarray:
    """(N,) the steps outside the scenario's disturbance and the leg's spring-back after it
    (``spring_back_s``, s), and outside the deceleration of a stop (the robot stiffening while
    the leg still moves)."""
    s = log.scenario
    outside = (log.time_s < s.onset_s) | (log.time_s > s.end_s + spring_back_s)
    return outside & np.array([x is not State.SAFE_STOP for x in log.state])


@dataclass(frozen=True)
class RunVerdict:
    """One run against the criteria.

    Attributes
    ----------
    scenario, seed
        What was run.
    back : bool
        The run ends in ``tracking`` (and the leg stayed in the model's range).
    command_peak_N : float
        Largest certified (commanded) knee shear while moving (N).
    settled_peak_N : float
        Largest simulated-leg knee shear on :func:`settled_steps` (N).
    settled_peak_t_s : float
        When it occurred, after the disturbance's end (s; negative: before the onset).
    stopped : str or None
        Why the corrector stopped, if it did.
    reference_peak_N : float
        Largest simulated shear of the unperturbed run with the same noise (the seed's
        ``nominal``) on the same steps (N); NaN without one.
    paused : int
        How many times the corrector paused (:mod:`rehabplan.online.pausing`).
    """

    scenario: str
    seed: int
    back: bool
    command_peak_N: float
    settled_peak_N: float
    settled_peak_t_s: float
    stopped: str | None
    reference_peak_N: float = float("nan")
    paused: int = 0

    def meets(self, limit_N: float, tolerance_N: float = ACTUAL_TOLERANCE_N) -> bool:
        """Back to tracking, the commanded shear within ``limit_N`` and the settled simulated
        shear within ``limit_N + tolerance_N`` (N)."""
        return (
            self.back
            and self.command_peak_N <= limit_N
            and self.settled_peak_N <= limit_N + tolerance_N
        )

    def meets_over_reference(self, limit_N: float, tolerance_N: float = ACTUAL_TOLERANCE_N) -> bool:
        """As :meth:`meets`, the settled simulated shear measured against the unperturbed
        run's with the same noise where that is over ``limit_N``: within
        ``max(limit_N, reference_peak_N) + tolerance_N`` (N).  What the perturbation and its
        recovery add, the patient's own muscle noise set aside."""
        ceiling = (
            max(limit_N, self.reference_peak_N) if np.isfinite(self.reference_peak_N) else limit_N
        )
        return (
            self.back
            and self.command_peak_N <= limit_N
            and self.settled_peak_N <= ceiling + tolerance_N
        )


def verdict(log: SimulationLog, seed: int, reference: SimulationLog | None = None) -> RunVerdict:
    """The verdict of one logged run (of seed ``seed``), with the seed's unperturbed run
    ``reference`` (same start, steps and noise) if given."""
    moving = np.array([x not in STOPPING for x in log.state])
    command = log.knee_shear_command_N[moving]
    settled = settled_steps(log)
    actual = np.where(settled, log.knee_shear_actual_N, np.nan)
    finite = np.isfinite(actual)
    peak = int(np.nanargmax(actual)) if finite.any() else 0
    stops = [e for e in log.events if e.state in STOPPING]
    reference_peak = float("nan")
    if reference is not None:
        n = min(len(reference.time_s), len(log.time_s))
        same = reference.knee_shear_actual_N[:n][settled[:n]]
        if np.isfinite(same).any():
            reference_peak = float(np.nanmax(same))
    return RunVerdict(
        scenario=log.scenario.name,
        seed=seed,
        back=log.state[-1] is State.TRACKING and log.aborted is None,
        command_peak_N=float(np.nanmax(command)) if command.size else float("nan"),
        settled_peak_N=float(actual[peak]) if finite.any() else float("nan"),
        settled_peak_t_s=float(log.time_s[peak] - log.scenario.end_s),
        stopped=stops[0].reason if stops else (log.aborted or None),
        reference_peak_N=reference_peak,
        paused=sum(e.state is State.PAUSED for e in log.events),
    )


def perturbation_sweep(
    program: DesignedProgram,
    seeds: Iterable[int],
    *,
    names: tuple[str, ...] = PERTURBATIONS,
    knee: KneeShearModel | None = None,
    sim: SimulationSettings | None = None,
    reference: bool = True,
    online: OnlineSettings | None = None,
) -> dict[str, list[tuple[int, SimulationLog]]]:
    """Every scenario of ``names`` for every seed on ``program``'s simulated patient.

    A seed's scenarios run in lockstep from :data:`LEAD_S` before their (common) onset to
    :data:`SETTLE_S` after the longest one ends, with the seed's scenario jitter and sensor
    and muscle noise, the simulated leg's own knee shear computed.

    Parameters
    ----------
    program : DesignedProgram
        The designed program.
    seeds : iterable of int
        The seeds.
    names : tuple of str
        Scenario names (by default every perturbation).
    knee : KneeShearModel, optional
        A prebuilt knee model of the program (built here otherwise, once for all seeds).
    sim : SimulationSettings, optional
        The simulated patient's settings (e.g. without its muscle noise).
    reference : bool
        Also run ``nominal`` in each seed's lockstep (the same noise: common random numbers),
        the reference of :meth:`RunVerdict.meets_over_reference`.
    online : OnlineSettings, optional
        The correctors' settings (the defaults otherwise).

    Returns
    -------
    dict
        By scenario name (and ``nominal`` with ``reference``), the (seed, log) of each run
        in seed order.
    """
    knee = knee or KneeShearModel(
        KneeTable.build(program.designed, program.model, program.settings),
        program.model,
        program.settings,
    )
    period = float(program.designed.cycle.period)
    run = (*names, "nominal") if reference and "nominal" not in names else names
    logs: dict[str, list[tuple[int, SimulationLog]]] = {name: [] for name in run}
    for seed in seeds:
        scenarios = [make_scenario(name, period, seed=seed) for name in run]
        start = min(s.onset_s for s in scenarios) - LEAD_S
        duration = max(s.end_s for s in scenarios) - start + SETTLE_S
        correctors = [Corrector(program, online, knee=knee, start_s=start) for _ in scenarios]
        for log in simulate(
            program,
            scenarios,
            duration,
            start_s=start,
            seed=seed,
            sim=sim,
            correctors=correctors,
            actual_shear=True,
        ):
            logs[log.scenario.name].append((seed, log))
    return logs
