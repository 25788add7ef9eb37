"""The run-time layer: the corrector on the simulated patient for every scenario (speed and
shear limits, rejoining after perturbations, safe stops after faults), randomised fault
injection, and its lean models against the package's full ones (foot kinematics, inverse
kinematics, knee shear, program path) and against analytic properties (blend continuity and
limits, the least-norm force step)."""

from __future__ import annotations

import math
import os
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given
from hypothesis import settings as hyp_settings
from hypothesis import strategies as st
from reference_knee import interpolate as reference_interpolate
from reference_knee import reference_state

import rehabplan as rp
from rehabplan.cli import main
from rehabplan.designer import design
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.plans import evaluate
from rehabplan.io.outputs import write_program_outputs
from rehabplan.online import (
    SCENARIOS,
    Command,
    Corrector,
    FootKinematics,
    Kind,
    KneeShearModel,
    KneeTable,
    Measurement,
    OnlineSettings,
    PathLimits,
    ProgramPath,
    State,
    make_scenario,
    plan_blend,
    plan_stop,
    simulate,
)
from rehabplan.online.correction import ForceCorrection, min_norm_step, relaxed_hold_force
from rehabplan.online.path import CHECK_POINTS, exact_range, within_limits
from rehabplan.online.records import STOPPING
from rehabplan.online.sweep import (
    ACTUAL_TOLERANCE_N,
    PERTURBATIONS,
    perturbation_sweep,
    settled_steps,
    verdict,
)
from rehabplan.online.torque_margin import torque_margin_N, torque_slope
from rehabplan.robot.muscle_solve import solve_muscles
from rehabplan.settings import settings_from_dict
from rehabplan.units import DEG

QUICK = {
    "ga": {"population_size": 16, "max_generations": 4},
    "exercise": {"samples_per_cycle": 64, "search_samples_per_cycle": 32},
}
SEED = 2  # a seed whose quick search finds a feasible plan (tests/test_design.py)
PATIENT = rp.Patient(height_m=1.75, mass_kg=70.0, sex="male", side="right")
LEAD_S = 0.2
"""The simulated runs start this long before the scenarios' onset (≈ 0.3 T, the same for
every scenario of one seed) (s)."""
PERTURBED_S, FAULTED_S = 3.0, 0.9
"""Simulated time of the perturbation runs (onset, up to 1.6 s of disturbance, the rejoin) and
of the fault runs (onset and the stop) (s)."""
REJOIN_CYCLES = 2500
"""Control cycles (1 ms) after a perturbation ends within which the corrector is back on the
program: a blend takes at most ``blend_max_s`` = 4 s, in practice well under 2 s."""
STOP_CYCLES = 10
"""Control cycles after a fault's onset within which the corrector is stopping (the stale
timeout is 5 ms)."""
HOLD_S = 1.0
"""Time after the onset within which a stop is at rest and holding (s)."""
TABLE_TOLERANCE_N = 0.5
"""Largest difference between the tabulated shear model and the full model (N); the corrector
keeps ``shear_margin_N`` = 2 N of room for it."""
OFF_PROGRAM_TOLERANCE_N = 1.0
"""The same over random states of the whole grid, far from the program (N): the multilinear
interpolation's error grows with the distance from the program's states and with the shear."""
OFF_PROGRAM_RELATIVE = 0.02
"""... or 2 % of the shear where that is more: the interpolation error is relative to the
curvature of the tabulated terms, which grows with the load (2.6 N at high shear, far above the
limit where the corrector would stop anyway; the size depends on the program's grid)."""


@pytest.fixture(scope="module")
def program():
    return design(PATIENT, settings_from_dict(QUICK), optimizer="ga", seed=SEED)


@pytest.fixture(scope="module")
def start_s(program) -> float:
    """Controller time the simulated runs start at (s): shortly before the seed-0 onset."""
    return make_scenario("nominal", program.designed.cycle.period, seed=0).onset_s - LEAD_S


@pytest.fixture(scope="module")
def knee(program) -> KneeShearModel:
    return KneeShearModel(
        KneeTable.build(program.designed, program.model, program.settings),
        program.model,
        program.settings,
    )


@pytest.fixture(scope="module")
def runs(program, knee, start_s):
    """Every scenario simulated once (seed 0), by name."""
    period = program.designed.cycle.period
    scenarios = [make_scenario(name, period, seed=0) for name in SCENARIOS]
    kw = dict(start_s=start_s, knee=knee)
    perturbed = [s for s in scenarios if s.kind is not Kind.FAULT]
    faulted = [s for s in scenarios if s.kind is Kind.FAULT]
    kw["actual_shear"] = True
    logs = simulate(program, perturbed, PERTURBED_S, **kw)
    logs += simulate(program, faulted, FAULTED_S, **kw)
    return {log.scenario.name: log for log in logs}


def reference_shear(
    program, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, force: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """‖knee shear‖ (N) and feasibility of exercised-joint states (N, m) under robot forces
    (N, 3) by the package's full, vectorised chain: analyse → solve_muscles → knee_load."""
    model, s = program.model, program.settings
    joints = [model.dof_names.index(j) for j in program.designed.plan.joints]
    full = [
        np.broadcast_to(np.array(s.exercise.posture_rad()), (q.shape[0], 7)).copy(),
        np.zeros((q.shape[0], 7)),
        np.zeros((q.shape[0], 7)),
    ]
    for array, part in zip(full, (q, qd, qdd)):
        array[:, joints] = part
    analysis = model.analyse(*full, coriolis=s.exercise.coriolis, axis=s.knee.compression_axis)
    solution = solve_muscles(analysis, Context.build(model, s).muscles, force)
    return analysis.knee_load(solution.forces, force).shear_magnitude_N, solution.feasible


def certified_or_ridden_out(log, limit: float) -> bool:
    """The commanded shear while moving is within ``limit`` (N), but on the steps of a logged
    ride-out (``[online] ride_out_s``), where it is within ``ride_out_excess_N`` more."""
    online = OnlineSettings()
    moving = np.array([s not in STOPPING for s in log.state])
    over = moving & ~(log.knee_shear_command_N <= limit)
    starts = [e.t_s for e in log.events if e.reason.startswith("riding out")]
    ridden = np.zeros_like(over)
    for t in starts:
        ridden |= (log.time_s >= t - 1e-9) & (log.time_s < t + online.ride_out_s)
    return bool(
        np.all(ridden[over])
        and np.all(log.knee_shear_command_N[over] <= limit + online.ride_out_excess_N)
    )


# ---- every scenario on the simulated patient ------------------------------------------------
@pytest.mark.parametrize("name", SCENARIOS)
def test_commanded_motion_never_exceeds_the_speed_and_acceleration_limits(
    runs, program, name: str
) -> None:
    log = runs[name]
    assert log.aborted is None
    speed = program.settings.limits.max_speed_deg_s * DEG
    acceleration = OnlineSettings().max_acceleration_deg_s2 * DEG
    assert np.abs(log.qd_command).max() <= speed
    assert np.abs(log.qdd_command).max() <= acceleration
    # the commanded path is continuous but where a re-plan re-anchors it at the measured angles
    jumps = log.time_s[1:][
        np.abs(np.diff(log.q_command, axis=0)).max(axis=1) > speed * 1e-3 * 1.001
    ]
    replans = [e.t_s for e in log.events if e.state is State.CORRECTING]
    assert all(any(abs(t - r) < 1e-9 for r in replans) for t in jumps)


@pytest.mark.parametrize("name", SCENARIOS)
def test_commanded_state_shear_is_within_the_limit_unless_stopping(
    runs, program, name: str
) -> None:
    """The corrector's certificate, and the full model's shear of the same commanded states
    (every 10th cycle) under the commanded force."""
    log = runs[name]
    limit = program.settings.limits.knee_shear_N
    moving = np.array([s not in STOPPING for s in log.state])
    assert moving[0] and certified_or_ridden_out(log, limit)
    assert np.all(np.isnan(log.knee_shear_command_N[~moving]))
    # the simulated leg itself, outside the disturbance (holds included): within the limit, or
    # after a perturbation within what the unperturbed run with the same muscle noise reaches
    # on the same steps (the noise alone takes a program near its limit over it), + 2 N
    ceiling = limit
    if log.scenario.kind is Kind.PERTURBATION:
        ceiling = max(limit, verdict(log, 0, runs["nominal"]).reference_peak_N)
    assert np.nanmax(log.knee_shear_actual_N[settled_steps(log)]) <= ceiling + ACTUAL_TOLERANCE_N
    rows = np.flatnonzero(moving)[::10]
    shear, feasible = reference_shear(
        program,
        log.q_command[rows],
        log.qd_command[rows],
        log.qdd_command[rows],
        log.force_command_N[rows],
    )
    assert feasible.all()
    assert shear.max() <= limit + TABLE_TOLERANCE_N


@pytest.mark.parametrize("name", SCENARIOS)
def test_logged_shear_is_at_least_the_commanded_states(runs, knee, name: str) -> None:
    """Where the commanded state is not the measured one (beyond ``same_state_deg`` and
    ``same_state_rad_s``, so that it is certified on its own), the logged shear of a command
    is at least the knee model's shear of the commanded state under the commanded force: the
    log reports the certified states' largest shear, not the measured state's alone."""
    log = runs[name]
    online = OnlineSettings()
    moving = np.array([s not in STOPPING for s in log.state])
    apart = (np.abs(log.q_command - log.q_estimate).max(axis=1) > online.same_state_deg * DEG) | (
        np.abs(log.qd_command - log.qd_estimate).max(axis=1) > online.same_state_rad_s
    )
    for i in np.flatnonzero(moving & apart):
        state = knee.evaluate(
            log.q_command[i], log.qd_command[i], log.qdd_command[i], log.force_command_N[i]
        )
        assert state is not None
        assert state.magnitude_N <= log.knee_shear_command_N[i] + 1e-6, log.time_s[i]


@pytest.mark.parametrize(
    "name", [n for n in SCENARIOS if make_scenario(n, 9.0).kind is Kind.PERTURBATION]
)
def test_transient_perturbations_are_corrected_and_rejoin_the_program(
    runs, program, name: str
) -> None:
    log = runs[name]
    s = log.scenario
    states = set(log.state)
    assert State.SAFE_STOP not in states and State.HOLDING not in states
    replans = [e for e in log.events if e.state is State.CORRECTING]
    assert replans and s.onset_s <= replans[0].t_s <= s.end_s  # the perturbation was noticed
    assert log.events[-1].state is State.TRACKING and log.state[-1] is State.TRACKING
    assert (log.events[-1].t_s - s.end_s) * 1e3 <= REJOIN_CYCLES
    # the corrector deviated from the program on its clock (it re-planned) and is back on the
    # program (``q_planned``: at the phase it rejoined, the program waiting for the leg)
    onset = np.searchsorted(log.time_s, s.onset_s)
    clock = ProgramPath(program.designed.cycle)
    on_clock = np.array([clock.state(float(t))[0] for t in log.time_s[onset:]])
    assert (
        np.abs(log.q_command[onset:] - on_clock).max() > OnlineSettings().replan_threshold_deg * DEG
    )
    np.testing.assert_allclose(log.q_command[-1], log.q_planned[-1], atol=1e-9)
    assert (
        np.abs(log.q_actual[-1] - log.q_planned[-1]).max()
        < OnlineSettings().replan_threshold_deg * DEG
    )


def test_nominal_run_tracks_the_program(runs) -> None:
    log = runs["nominal"]
    assert log.events == () and set(log.state) == {State.TRACKING}
    np.testing.assert_allclose(log.q_command, log.q_planned, atol=1e-12)
    assert np.abs(log.q_actual - log.q_planned).max() < OnlineSettings().replan_threshold_deg * DEG


@pytest.mark.parametrize("name", [n for n in SCENARIOS if make_scenario(n, 9.0).kind is Kind.FAULT])
def test_faults_end_in_a_safe_stop_within_bounded_time(runs, program, knee, name: str) -> None:
    log = runs[name]
    s = log.scenario
    stop = log.first_time((State.SAFE_STOP,))
    hold = log.first_time((State.HOLDING,))
    assert stop is not None and hold is not None
    assert s.onset_s - 1e-9 <= stop <= s.onset_s + STOP_CYCLES * 1e-3
    assert stop < hold <= s.onset_s + HOLD_S
    held = log.time_s >= hold
    assert all(x is State.HOLDING for x in np.array(log.state, dtype=object)[held])
    assert np.all(log.qd_command[held] == 0.0)
    assert np.ptp(log.q_command[held], axis=0).max() == 0.0
    # held with a constant force, the relaxed leg's hold (its design is certified there) ...
    zero = np.zeros(len(log.joints))
    design = relaxed_hold_force(knee, log.q_command[-1], zero, zero, polish=True)
    assert design.state is not None and design.shear_N <= program.settings.limits.knee_shear_N
    assert np.ptp(log.force_command_N[held], axis=0).max() == 0.0
    assert np.linalg.norm(log.force_command_N[-1]) <= program.settings.robot.max_force_N
    # ... reached by a linear ramp from the last force: no sudden release
    stopping = np.flatnonzero((log.time_s >= stop) & ~held)
    target = log.force_command_N[-1]
    gap = np.linalg.norm(log.force_command_N[stopping] - target, axis=1)
    assert np.all(np.diff(gap) <= 1e-9)
    assert np.abs(np.diff(log.force_command_N[stopping], axis=0)).max() < 1.0
    # the simulated leg's knee shear stays within the limit through the hold
    limit = program.settings.limits.knee_shear_N
    assert np.nanmax(log.knee_shear_actual_N[held]) <= limit + ACTUAL_TOLERANCE_N
    assert np.isfinite(log.knee_shear_actual_N[held]).all()
    reason = log.events[0].reason
    expected = {
        "sensor_dropout": "NaN",
        "stuck_sensor": "stale",
        "force_spike": "over the robot's limit",
        "stop_request": "stop requested",
    }
    assert expected[name] in reason


def test_a_push_no_force_can_balance_ends_in_a_safe_stop(program, knee, start_s) -> None:
    """A push three times the scenario's: the corrector cannot keep the knee shear within the
    limit and stops, its commanded states certified until then."""
    base = make_scenario("voluntary_push", program.designed.cycle.period, seed=0)
    strong = replace(base, torque_N_m={k: 3.0 * v for k, v in base.torque_N_m.items()})
    log = simulate(program, [strong], 0.8, start_s=start_s, knee=knee)[0]
    stop = log.first_time((State.SAFE_STOP,))
    assert stop is not None and strong.onset_s < stop < strong.onset_s + 0.5
    assert certified_or_ridden_out(log, program.settings.limits.knee_shear_N)
    assert np.abs(log.qd_command).max() <= program.settings.limits.max_speed_deg_s * DEG


def test_same_seed_same_run_and_seeds_jitter_the_scenario(program, knee) -> None:
    period = program.designed.cycle.period
    assert make_scenario("force_spike", period, seed=3) == make_scenario(
        "force_spike", period, seed=3
    )
    assert (
        make_scenario("force_spike", period, seed=3).onset_s
        != make_scenario("force_spike", period, seed=4).onset_s
    )
    start = make_scenario("nominal", period, seed=1).onset_s
    scenario = replace(make_scenario("sudden_flexion", period, seed=1), onset_s=start + 0.05)
    a, b = (
        simulate(
            program,
            [scenario],
            0.15,
            start_s=start,
            knee=knee,
            seed=5,
        )[0]
        for _ in range(2)
    )
    np.testing.assert_array_equal(a.q_actual, b.q_actual)
    np.testing.assert_array_equal(a.force_command_N, b.force_command_N)


def test_unknown_scenario_is_a_config_error() -> None:
    with pytest.raises(rp.ConfigError, match="knee_spasm.*expected one of"):
        make_scenario("knee_spasm", 8.0)


# ---- randomised fault injection ---------------------------------------------------------------
def _measurement(corrector: Corrector, t: float, rng: np.random.Generator) -> Measurement:
    """A noisy sensor sample of a leg that follows the program exactly."""
    q = corrector.posture.copy()
    q[corrector.joints] = corrector.path.state(t)[0]
    wrench = np.concatenate(
        [corrector.design_force(t) + rng.normal(0.0, 0.5, 3), rng.normal(0.0, 0.02, 3)]
    )
    return Measurement(
        float(t),
        wrench,
        corrector.kinematics.point(q) + rng.normal(0.0, 2e-4, 3),
        corrector.kinematics.orientation(q),
    )


def _measurements(
    corrector: Corrector, times: np.ndarray, rng: np.random.Generator
) -> list[Measurement]:
    return [_measurement(corrector, float(t), rng) for t in times]


def _corrupt(kind: str, m: Measurement, value: float) -> Measurement:
    if kind == "nan_position":
        return replace(m, foot_position_m=np.array([np.nan, 0.0, 0.0]))
    if kind == "nan_force":
        w = m.force_torque.copy()
        w[int(abs(value) * 5) % 6] = np.nan
        return replace(m, force_torque=w)
    if kind == "inf_orientation":
        return replace(m, foot_orientation=np.full((3, 3), np.inf))
    if kind == "stale":
        return replace(m, timestamp_s=m.timestamp_s - 0.006 - abs(value))
    if kind == "future":
        return replace(m, timestamp_s=m.timestamp_s + 0.01 + abs(value))
    if kind == "force_over_limit":
        return replace(
            m,
            force_torque=np.concatenate(
                [np.array([0.0, 0.0, 210.0 + 500.0 * abs(value)]), m.force_torque[3:]]
            ),
        )
    if kind == "torque_out_of_range":
        return replace(
            m,
            force_torque=np.concatenate(
                [m.force_torque[:3], np.array([150.0 + abs(value), 0.0, 0.0])]
            ),
        )
    if kind == "jump":
        return replace(
            m, foot_position_m=m.foot_position_m + np.array([0.0, 0.05 + abs(value), 0.0])
        )
    if kind == "unreachable":
        return replace(m, foot_position_m=np.array([0.0, -2.0 - abs(value), 0.0]))
    if kind == "bad_shape":
        return replace(m, force_torque=np.zeros(5))
    if kind == "not_a_measurement":
        return None  # type: ignore[return-value]
    raise AssertionError(kind)


FAULTS = (
    "nan_position",
    "nan_force",
    "inf_orientation",
    "stale",
    "future",
    "force_over_limit",
    "torque_out_of_range",
    "jump",
    "unreachable",
    "bad_shape",
    "not_a_measurement",
    "time_backwards",
    "stop_request",
)


@hyp_settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    kind=st.sampled_from(FAULTS),
    at=st.integers(1, 40),
    value=st.floats(-3.0, 3.0),
    phase=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**16),
)
def test_injected_faults_never_raise_and_end_in_a_safe_stop(
    program, knee, kind: str, at: int, value: float, phase: float, seed: int
) -> None:
    start = phase * program.designed.cycle.period
    corrector = Corrector(program, knee=knee, start_s=start)
    rng = np.random.default_rng(seed)
    speed = program.settings.limits.max_speed_deg_s * DEG
    commands: list[Command] = []
    for k in range(at + int(HOLD_S * 1e3)):
        t = start + 1e-3 * k
        m = _measurement(corrector, t, rng)
        if commands and commands[-1].state is State.HOLDING and k > at + 5:
            break
        if k == at:
            if kind == "stop_request":
                corrector.request_stop("operator")
            elif kind == "time_backwards":
                t = t - 0.5
            else:
                m = _corrupt(kind, m, value)
        command = corrector.step(t, m)
        assert isinstance(command, Command)
        commands.append(command)
        if k < at:
            assert command.state is State.TRACKING
    assert commands[at].state is State.SAFE_STOP and commands[at].reason
    # held with a force no larger than the robot's limit (the relaxed leg's hold)
    assert commands[-1].state is State.HOLDING
    assert np.linalg.norm(commands[-1].force_N) <= program.settings.robot.max_force_N
    assert all(
        np.all(np.isfinite(c.foot_position_m)) and np.all(np.isfinite(c.force_N)) for c in commands
    )
    assert max(float(np.abs(c.qd_rad_s).max()) for c in commands) <= speed
    assert [e.state for e in corrector.events] == [State.SAFE_STOP, State.HOLDING]


def test_an_internal_error_is_a_safe_stop_not_an_exception(
    program, knee, monkeypatch: pytest.MonkeyPatch
) -> None:
    corrector = Corrector(program, knee=knee)
    stream = _measurements(corrector, np.arange(5) * 1e-3, np.random.default_rng(0))
    for k in range(3):
        assert corrector.step(k * 1e-3, stream[k]).state is State.TRACKING

    def broken(*args, **kwargs):
        raise FloatingPointError("boom")

    monkeypatch.setattr(corrector.knee, "prepare", broken)
    command = corrector.step(3e-3, stream[3])
    assert (
        command.state is State.SAFE_STOP
        and "internal error: FloatingPointError: boom" in command.reason
    )
    assert corrector.step(4e-3, stream[4]).state is State.SAFE_STOP


# ---- the lean models against the package's full ones -------------------------------------------
@pytest.mark.parametrize("side", ["right", "left"])
def test_foot_kinematics_match_the_model_to_rounding(side: str) -> None:
    model = rp.build_model(replace(PATIENT, side=side))
    kin = FootKinematics(model)
    rng = np.random.default_rng(7)
    q = rng.uniform(model.dof_ranges[:, 0], model.dof_ranges[:, 1], size=(25, 7))
    expected = model.foot_point(q)
    pose = model.pose(q)
    mirror = np.array([1.0, 1.0, -1.0]) if side == "left" else np.ones(3)
    for i in range(q.shape[0]):
        point, jacobian = kin.point_and_jacobian(q[i])
        np.testing.assert_allclose(point, expected[i], rtol=0, atol=1e-12)
        # the Jacobian against central differences of the model's own foot point
        h = 1e-6
        numeric = np.stack(
            [
                (
                    model.foot_point((q[i] + h * e)[None])[0]
                    - model.foot_point((q[i] - h * e)[None])[0]
                )
                / (2 * h)
                for e in np.eye(7)
            ],
            axis=1,
        )
        np.testing.assert_allclose(jacobian, numeric, rtol=0, atol=1e-7)
        rotation = pose.rot[i, 2] * mirror[:, None] * mirror[None, :]
        np.testing.assert_allclose(kin.orientation(q[i]), rotation, rtol=0, atol=1e-12)


def test_inverse_kinematics_round_trip(standard_model: rp.LegModel) -> None:
    kin = FootKinematics(standard_model)
    rng = np.random.default_rng(11)
    dofs = np.array([0, 3])
    for _ in range(20):
        q = np.zeros(7)
        q[dofs] = rng.uniform([0.05, 0.1], [1.4, 1.9])
        guess = q.copy()
        guess[dofs] += rng.uniform(-0.05, 0.05, 2)
        for orientation in (None, kin.orientation(q)):
            ik = kin.solve(
                guess, dofs, kin.point(q), orientation, iterations=20, tolerance_rad=1e-12
            )
            np.testing.assert_allclose(ik.q, q, rtol=0, atol=1e-8)
            assert ik.residual_m < 1e-9
    # an unreachable pose leaves a residual the corrector reads as out of range
    far = kin.solve(np.zeros(7), dofs, np.array([0.0, -3.0, 0.0]), iterations=20)
    assert far.residual_m > OnlineSettings().ik_tolerance_m


def test_knee_shear_model_matches_the_full_evaluation_of_the_program(program, knee) -> None:
    ev = program.designed
    joints = [program.model.dof_names.index(j) for j in ev.plan.joints]
    warm = None
    for i in range(ev.q.shape[0]):
        state = knee.evaluate(
            ev.q[i, joints], ev.qd[i, joints], ev.qdd[i, joints], ev.f_ext[i], warm
        )
        assert state is not None
        warm = state.warm_start
        np.testing.assert_allclose(
            state.shear_N, ev.knee.shear_N[i], rtol=0, atol=TABLE_TOLERANCE_N
        )


def test_knee_shear_model_applies_the_programs_recruitment_floors(program) -> None:
    """With a co-contraction floor the run-time model's shear is the full evaluation's under
    the same floors, and differs from the paper's recruitment (the floors are not ignored)."""
    settings = settings_from_dict(
        {**program.settings.to_dict(), "muscles": {"recruitment": "co_contraction"}}
    )
    ev = evaluate(program.designed.plan, program.model, settings)
    floored = KneeShearModel(KneeTable.build(ev, program.model, settings), program.model, settings)
    joints = [program.model.dof_names.index(j) for j in ev.plan.joints]
    moved = 0.0
    for i in range(0, ev.q.shape[0], 4):
        state = floored.evaluate(ev.q[i, joints], ev.qd[i, joints], ev.qdd[i, joints], ev.f_ext[i])
        assert state is not None
        np.testing.assert_allclose(
            state.shear_N, ev.knee.shear_N[i], rtol=0, atol=TABLE_TOLERANCE_N
        )
        moved = max(
            moved, float(np.abs(ev.knee.shear_N[i] - program.designed.knee.shear_N[i]).max())
        )
    assert moved > 5 * TABLE_TOLERANCE_N


def test_knee_shear_model_matches_solve_muscles_off_the_program(program, knee) -> None:
    """Random states over the tabulated grid and random forces: the shear, and its force slope
    against central differences of the full chain."""
    rng = np.random.default_rng(3)
    t = knee.table
    n = 40
    q = rng.uniform(
        t.lower_rad,
        t.lower_rad + t.step_rad * (np.array(t.shape) - 1),
        size=(n, t.joint_index.size),
    )
    qd = rng.uniform(-1.5, 1.5, size=q.shape)
    qdd = rng.uniform(-8.0, 8.0, size=q.shape)
    force = rng.uniform(-30.0, 30.0, size=(n, 3))
    shear, feasible = reference_shear(program, q, qd, qdd, force)
    lean = [knee.evaluate(q[i], qd[i], qdd[i], force[i]) for i in range(n)]
    checked = 0
    for i in range(n):
        assert (lean[i] is not None) == bool(feasible[i])
        if lean[i] is None:
            continue
        checked += 1
        allowed = max(OFF_PROGRAM_TOLERANCE_N, OFF_PROGRAM_RELATIVE * shear[i])
        assert abs(lean[i].magnitude_N - shear[i]) <= allowed, (i, shear[i])
    assert checked >= n // 2
    # the slope, including the muscles' response, against the same model's finite differences
    i = next(i for i in range(n) if lean[i] is not None)
    prepared = knee.prepare(q[i], qd[i], qdd[i])
    slope = knee.slope(lean[i])
    for j in range(3):
        e = np.zeros(3)
        e[j] = 1e-3
        up, down = (
            knee.solve(prepared, force[i] + e, lean[i].warm_start),
            knee.solve(prepared, force[i] - e, lean[i].warm_start),
        )
        np.testing.assert_allclose(
            slope[:, j], (up.shear_N - down.shear_N) / 2e-3, rtol=0, atol=2e-3
        )


def test_compiled_knee_model_matches_its_numpy_reference(program, knee) -> None:
    """Random states over the grid (and a margin outside it) and random forces: the compiled
    per-step kernels (interpolation, the state's demand and Hill bounds, the muscle solve and
    the knee reaction) against the same table and model in NumPy, the muscles by the full
    solver: the same optimum to the solvers' tolerance, the same grid and feasibility
    verdicts."""
    rng = np.random.default_rng(5)
    t = knee.table
    high = t.lower_rad + t.step_rad * (np.array(t.shape) - 1)
    checked = 0
    for _ in range(40):
        q = rng.uniform(t.lower_rad - 0.05, high + 0.05)
        qd = rng.uniform(-1.5, 1.5, q.size)
        qdd = rng.uniform(-8.0, 8.0, q.size)
        force = rng.uniform(-30.0, 30.0, 3)
        row = reference_interpolate(t, q)
        node = t.interpolate(q)
        assert (row is None) == (node is None)
        if row is None:
            continue
        np.testing.assert_allclose(
            node["arms"].ravel(), row[: node["arms"].size], rtol=1e-12, atol=1e-15
        )
        expected = reference_state(t, program.model, program.settings, q, qd, qdd, force)
        prepared = knee.prepare(q, qd, qdd)
        assert prepared is not None
        state = knee.solve(prepared, force)
        assert (state is None) == (expected is None)
        if state is None:
            continue
        checked += 1
        demand = prepared.demand0 + prepared.demand_slope @ force
        np.testing.assert_allclose(demand, expected["demand"], rtol=0, atol=1e-5)
        np.testing.assert_allclose(prepared.lo, expected["lo"], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(
            prepared.lo + prepared.delta, expected["hi"], rtol=1e-12, atol=1e-9
        )
        np.testing.assert_allclose(
            state.muscle_forces_N, expected["muscle_forces_N"], rtol=1e-5, atol=1e-3
        )
        np.testing.assert_allclose(state.shear_N, expected["shear_N"], rtol=0, atol=1e-3)
    assert checked >= 10


def test_torque_margin_is_the_shear_rise_of_an_extra_muscle_torque(program, knee) -> None:
    """The shear's slope in the muscles' torque at the exercised DOFs against central
    differences of the same model (the muscles supplying that much more), and the margin: the
    largest first-order rise of ‖shear‖ over a ball of extra torques, reached along the
    gradient, none higher on the ball's boundary; zero for a zero radius."""
    rng = np.random.default_rng(5)
    ev = program.designed
    joints = knee.table.joint_index
    checked = 0
    for i in rng.choice(ev.q.shape[0], 6, replace=False):
        force = np.asarray(ev.f_ext[i], dtype=float)
        state = knee.evaluate(ev.q[i, joints], ev.qd[i, joints], ev.qdd[i, joints], force)
        if state is None or state.magnitude_N < 1.0:
            continue
        checked += 1
        slope = torque_slope(knee, state)
        assert slope.shape == (2, joints.size)
        for j in range(joints.size):
            extra = np.zeros(7)
            extra[joints[j]] = 1e-3
            up = knee.solve(knee.with_torque(state.prepared, -extra), force, state.warm_start)
            down = knee.solve(knee.with_torque(state.prepared, extra), force, state.warm_start)
            np.testing.assert_allclose(
                slope[:, j], (up.shear_N - down.shear_N) / 2e-3, rtol=0, atol=2e-3
            )
        radius = 0.3
        margin = torque_margin_N(knee, state, radius)
        gradient = (state.shear_N / state.magnitude_N) @ slope
        assert margin == pytest.approx(radius * np.linalg.norm(gradient))
        directions = rng.normal(size=(200, joints.size))
        ball = radius * directions / np.linalg.norm(directions, axis=1)[:, None]
        assert np.max(ball @ gradient) <= margin + 1e-12
        assert torque_margin_N(knee, state, 0.0) == 0.0
    assert checked >= 3


def test_program_path_equals_the_quintic_cycle(program) -> None:
    cycle = program.designed.cycle
    path = ProgramPath(cycle)
    t = np.linspace(-3.0, 2.5 * cycle.period, 301)
    q, qd, qdd = cycle.sample(t)[:3]
    for k, tk in enumerate(t):
        a, b, c = path.state(float(tk))
        np.testing.assert_allclose(a, q[k], atol=1e-12)
        np.testing.assert_allclose(b, qd[k], atol=1e-10)
        np.testing.assert_allclose(c, qdd[k], atol=1e-8)


@hyp_settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    t0=st.floats(0.0, 20.0),
    dq=st.lists(st.floats(-0.3, 0.3), min_size=2, max_size=2),
    dv=st.lists(st.floats(-1.5, 1.5), min_size=2, max_size=2),
)
@example(t0=0.375, dq=[0.0, -0.25], dv=[0.0, -0.078125])  # a start below the range moving out
def test_blend_is_c2_joins_the_program_and_respects_the_limits(
    program, t0: float, dq: list[float], dv: list[float]
) -> None:
    path = ProgramPath(program.designed.cycle)
    limits = PathLimits(math.pi, 1500 * DEG, np.array([0.0, 0.0]), np.array([90.0, 130.0]) * DEG)
    q0, v0, a0 = path.state(t0)
    q0 = q0 + np.array(dq)
    v0 = np.clip(v0 + np.array(dv), -0.9 * limits.speed_rad_s, 0.9 * limits.speed_rad_s)
    durations = tuple(np.geomspace(0.25, 4.0, 13))
    blend = plan_blend(t0, q0, v0, a0, path, durations, limits)
    if blend is None:
        return
    # starts at the given state, ends on the program with equal position, velocity, acceleration
    for got, want in zip(blend.state(t0), (q0, v0, a0)):
        np.testing.assert_allclose(got, want, atol=1e-9)
    for got, want in zip(blend.state(blend.end_s), path.state(blend.end_s)):
        np.testing.assert_allclose(got, want, atol=1e-7)
    # the limits on a grid far denser than the planner's; the range (widened to hold the
    # start, which may lie outside it) is checked exactly by the planner, so a start on a range
    # limit moving out of it is never taken further out
    t = np.linspace(t0, blend.end_s, 2001)
    states = np.array([np.concatenate(blend.state(tk)) for tk in t])
    assert np.abs(states[:, 2:4]).max() <= limits.speed_rad_s
    assert np.abs(states[:, 4:6]).max() <= limits.acceleration_rad_s2
    assert np.all(states[:, :2] >= np.minimum(limits.lower_rad, q0) - 1e-12) and np.all(
        states[:, :2] <= np.maximum(limits.upper_rad, q0) + 1e-12
    )
    # C²: the acceleration changes by at most jerk·dt between grid points (no jumps)
    dt = t[1] - t[0]
    assert (
        np.abs(np.diff(states[:, 4:6], axis=0)).max()
        < 60.0 * limits.acceleration_rad_s2 / blend.duration_s * dt + 1e-9
    )


@hyp_settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    t=st.floats(0.0, 20.0),
    delay=st.floats(0.0, 2.0),
    offset=st.lists(st.floats(-0.3, 0.3), min_size=2, max_size=2),
    window=st.floats(0.0, 1.5),
)
def test_a_rejoin_phase_only_waits_and_comes_no_farther_from_the_leg(
    program, t: float, delay: float, offset: list[float], window: float
) -> None:
    """The program's new phase is a wait of at most the window (never a skip ahead), and its
    state is at least as near to the leg's angles as the current phase's."""
    path = ProgramPath(program.designed.cycle)
    path.delay_s = delay
    q = path.state(t)[0] + np.array(offset)
    chosen = path.nearest_delay(t, q, window, 0.01)
    assert path.delay_s == delay  # the search leaves the path as it was
    assert delay - 1e-12 <= chosen <= delay + window + 1e-12
    before = np.abs(path.state(t)[0] - q).max()
    path.delay_s = chosen
    assert np.abs(path.state(t)[0] - q).max() <= before + 1e-12


def test_a_correction_restarts_where_the_muscles_balance_the_force(program, knee) -> None:
    """From a base force under which the muscles cannot balance a program state, the
    correction restarts from a nearby force where they can whenever the pattern reaches one,
    and what it returns is what the model gives at its force."""
    from rehabplan.online.correction import (
        SEARCH_DIRECTIONS,
        SEARCH_STEPS_N,
        UNCERTIFIED,
        correct_force,
    )

    limit = program.settings.limits.knee_shear_N
    path = ProgramPath(program.designed.cycle)
    tried = 0
    for t in np.linspace(0.0, path.period, 8, endpoint=False):
        state = path.state(float(t))
        unbalanced = [
            f
            for f in 200.0 * np.concatenate([np.eye(3), -np.eye(3)])
            if knee.evaluate(*state, f) is None
        ]
        if not unbalanced:
            continue
        base = unbalanced[0]
        tried += 1
        result = correct_force(knee, (state,), base, limit - 2.0, limit, 1e6, (None,), 8)
        reachable = any(
            knee.evaluate(*state, base + size * d) is not None
            for size in SEARCH_STEPS_N
            for d in SEARCH_DIRECTIONS
        )
        assert (result.reason != UNCERTIFIED) == reachable
        if reachable:
            again = knee.evaluate(*state, result.force_N)
            assert again is not None and result.corrected
            assert again.magnitude_N == pytest.approx(result.shear_N[0], abs=1e-6)
    assert tried


def test_exact_range_sees_an_extremum_between_the_check_samples() -> None:
    # q(s) = (s − c)² − (s − c)³ with c between two check samples: its least value, 0 at s = c,
    # lies between the samples, where the grid alone sees only positive values
    c = 0.51  # 24.48 check intervals
    p = np.polynomial.Polynomial([-c, 1.0]) ** 2 - np.polynomial.Polynomial([-c, 1.0]) ** 3
    coeffs = np.zeros((1, 6))
    coeffs[0, : len(p.coef)] = p.coef
    low, high = exact_range(coeffs)
    grid = coeffs[0] @ np.stack([np.linspace(0, 1, CHECK_POINTS) ** k for k in range(6)])
    assert grid.min() > 1e-6 and abs(low[0]) < 1e-12
    assert high[0] == pytest.approx(max(c**2 + c**3, (1 - c) ** 2 - (1 - c) ** 3), abs=1e-12)
    limits = PathLimits(1e3, 1e3, np.array([0.5 * grid.min()]), np.array([1.0]))
    assert not within_limits(coeffs, 1.0, limits)


def test_stop_comes_to_rest_within_the_limits() -> None:
    limits = PathLimits(math.pi, 1500 * DEG, np.array([0.0, 0.0]), np.array([1.6, 2.3]))
    q0, v0, a0 = np.array([0.5, 1.0]), np.array([2.5, -3.0]), np.array([4.0, -6.0])
    stop, in_range = plan_stop(1.0, q0, v0, a0, tuple(np.geomspace(0.02, 5.0, 40)), limits)
    assert in_range
    q, qd, qdd = stop.state(stop.end_s)
    np.testing.assert_allclose(qd, 0.0, atol=1e-12)
    np.testing.assert_allclose(qdd, 0.0, atol=1e-9)
    np.testing.assert_allclose(
        q, q0 + 0.5 * v0 * stop.duration_s + a0 * stop.duration_s**2 / 12.0, atol=1e-12
    )
    grid = np.array([np.concatenate(stop.state(t)) for t in np.linspace(1.0, stop.end_s, 1001)])
    assert (
        np.abs(grid[:, 2:4]).max() <= limits.speed_rad_s
        and np.abs(grid[:, 4:6]).max() <= limits.acceleration_rad_s2
    )


@hyp_settings(max_examples=60, deadline=None)
@given(
    rows=st.lists(st.lists(st.floats(-5, 5), min_size=3, max_size=3), min_size=1, max_size=3),
    bounds=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
)
# near-parallel normals: the exact least-norm step is ~1e135 long, its active set's Gram
# matrix singular to working precision
@example(rows=[[0.0, 0.0, 0.0], [0.0, 1.0, 1.0], [0.0, 0.0, -1.05e-135]], bounds=[0.0, 0.0, -1.0])
def test_min_norm_step_is_the_least_norm_feasible_step(
    rows: list[list[float]], bounds: list[float]
) -> None:
    """Against the KKT conditions of min ‖x‖² s.t. A x ≤ b, and against random feasible points."""
    a, b = np.array(rows), np.array(bounds[: len(rows)])
    x = min_norm_step(a, b)
    rng = np.random.default_rng(0)
    samples = rng.normal(scale=10.0, size=(4000, 3))
    feasible = samples[np.all(samples @ a.T <= b + 1e-9, axis=1)]
    if x is None:
        assert feasible.shape[0] == 0
        return
    assert np.all(a @ x <= b + 1e-7)
    if feasible.shape[0]:
        assert x @ x <= (feasible**2).sum(axis=1).min() + 1e-7


# ---- the command line -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def folder(program, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("online") / "design"
    write_program_outputs(program, out, figures=False)
    return out


def test_cli_simulate_writes_the_log_and_the_figure(
    folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sim"
    args = [
        "simulate",
        str(folder),
        "--scenario",
        "stop_request",
        "--seed",
        "1",
        "--duration",
        "1.0",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "safe_stop" in err
    peak = re.search(r"peak simulated knee shear after the stop ([0-9.]+) N", err)
    assert peak is not None
    log = out / "simulation_stop_request.csv"
    assert {p.name for p in out.iterdir()} == {log.name, "simulation_stop_request.png"}
    lines = log.read_text().splitlines()
    header = lines[0].split(",")
    assert header[:3] == ["time_s", "state", "hip_flexion_planned_rad"]
    for column in (
        "knee_flexion_actual_rad",
        "force_command_x_N",
        "force_measured_z_N",
        "knee_shear_command_N",
        "knee_shear_actual_N",
        "plate_moment_z_N_m",
        "program_delay_s",
    ):
        assert column in header
    assert len(lines) == 1 + 1000  # from 0.5 s before the onset (the default start)
    states = [line.split(",")[1] for line in lines[1:]]
    assert states[0] == "tracking" and states[-1] == "holding" and "safe_stop" in states
    assert (out / "simulation_stop_request.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the printed peak is the log's own, over the stop and the hold
    shear = header.index("knee_shear_actual_N")
    after = [
        float(line.split(",")[shear])
        for line in lines[1:]
        if line.split(",")[1] in {"safe_stop", "holding", "lowering"} and line.split(",")[shear]
    ]
    assert float(peak.group(1)) == pytest.approx(max(after), abs=0.05)


@pytest.mark.parametrize(
    "extra, flag",
    [
        (["--scenario", "knee_spasm"], "--scenario"),
        (["--scenario", "nominal", "--duration", "0"], "--duration"),
        (["--scenario", "nominal", "--duration", "120"], "--duration"),
        (["--scenario", "nominal", "--start", "-1"], "--start"),
    ],
)
def test_cli_simulate_bad_input_exits_2_and_writes_nothing(
    folder: Path, tmp_path: Path, extra: list[str], flag: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sim"
    assert main(["simulate", str(folder), *extra, "--out", str(out)]) == 2
    assert flag in capsys.readouterr().err
    assert not out.exists()


def test_cli_simulate_needs_a_design_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["simulate", str(tmp_path / "missing"), "--scenario", "nominal"]) == 2
    assert "not found; expected the output folder" in capsys.readouterr().err.replace("\n", "")
    assert not (tmp_path / "missing").exists()


# ---- the simulated leg's knee reaction: every load it receives -------------------------------
@pytest.fixture(scope="module")
def accounted(program, knee, start_s):
    """A spasm and a push (tracking, correcting) and a stop (holding) on the simulated patient,
    with the simulated leg's own knee shear."""
    period = program.designed.cycle.period
    names = ("knee_extensor_spasm", "stop_request", "voluntary_push")
    scenarios = [make_scenario(n, period, seed=0) for n in names]
    return simulate(
        program,
        scenarios,
        1.5,
        start_s=start_s,
        knee=knee,
        actual_shear=True,
    )


def _newton_shear(program, log, k: int, forces: np.ndarray) -> np.ndarray:
    """Knee shear (2,) N at step k by Newton's law on tibia + foot: the centres of mass'
    accelerations by second differences of their simulated positions (independent of the
    model's acceleration formulas), the robot's applied force, gravity and the muscles' pulls."""
    from rehabplan.model.analysis import split_knee_load
    from rehabplan.model.kinematics import points_world

    model, s = program.model, program.settings
    joints = [model.dof_names.index(j) for j in log.joints]
    q = np.broadcast_to(np.array(s.exercise.posture_rad()), (3, 7)).copy()
    q[:, joints] = log.q_actual[k - 1 : k + 2]
    inertia = model.scaled.inertia
    bodies = np.array([1, 2])
    com = points_world(model.pose(q), bodies, inertia.com[bodies])  # (3, 2, 3)
    dt = float(log.time_s[1] - log.time_s[0])
    acceleration = (com[2] - 2.0 * com[1] + com[0]) / dt**2
    analysis = model.analyse(q[1:2], np.zeros((1, 7)), np.zeros((1, 7)))
    pull = analysis.knee_pull[0]  # (27, 3) right-leg frame, tibia + foot
    reaction = (
        np.einsum("b,bi->i", inertia.mass[bodies], acceleration - model.gravity)
        - log.force_applied_N[k]
        - forces @ pull
    )
    tibia = analysis.tibia_rotation[0].T @ reaction
    return split_knee_load(tibia[None], model.compression_axis(s.knee.compression_axis)).shear_N[0]


@pytest.mark.parametrize("wanted", [State.TRACKING, State.CORRECTING, State.HOLDING])
def test_simulated_knee_shear_obeys_newtons_law_with_every_load(
    program, knee, accounted, wanted
) -> None:
    from rehabplan.online.leg_dynamics import actual_knee_state

    model = program.model
    checked = 0
    for log in accounted:
        steps = [k for k in range(1, len(log.state) - 1) if log.state[k] is wanted]
        for k in steps[len(steps) // 2 :: 97][:3]:
            dt = float(log.time_s[1] - log.time_s[0])
            qdd = (log.qd_actual[k + 1] - log.qd_actual[k]) / dt
            full = np.array(program.settings.exercise.posture_rad())
            full[[model.dof_names.index(j) for j in log.joints]] = log.q_actual[k]
            plate = knee.kinematics.frame(full).axes.T @ log.plate_moment_N_m[k]
            state = actual_knee_state(
                knee, log.q_actual[k], log.qd_actual[k], qdd, log.force_applied_N[k], plate
            )
            assert state is not None
            # the muscles supply the simulated muscle torques, no more (the plate's moment is
            # the plate's) ...
            joints = [model.dof_names.index(j) for j in log.joints]
            arms = model.analyse(full[None], np.zeros((1, 7)), np.zeros((1, 7))).moment_arms[0]
            supplied = arms[joints] @ state.muscle_forces_N
            assert supplied == pytest.approx(log.muscle_torque_N_m[k], abs=0.3)
            # ... and the reaction balances tibia + foot
            newton = _newton_shear(program, log, k, state.muscle_forces_N)
            assert state.shear_N == pytest.approx(newton, abs=0.5)
            assert log.knee_shear_actual_N[k] == pytest.approx(np.hypot(*newton), abs=0.5)
            checked += 1
    assert checked >= 2
    if wanted is State.HOLDING:
        # the discriminating case: the plate's moment is far from negligible in a hold
        holding = [i for i, s in enumerate(accounted[1].state) if s is State.HOLDING]
        assert np.abs(accounted[1].plate_moment_N_m[holding, 2]).min() > 5.0


# ---- the stop: a relaxed leg held and lowered -------------------------------------------------
def test_relaxed_hold_carries_the_exercised_dofs_with_little_shear(program, knee) -> None:
    """The hold leaves the muscles no net torque at the exercised DOFs (the robot's force and
    plate moment carry them) and keeps the relaxed leg's shear within the limit where the
    knee is bent; with the knee nearly straight the thigh's weight loads the knee beyond it
    whatever the robot does (docs/method.md, section 17)."""
    zero = np.zeros(2)
    joints = knee.table.joint_index
    limit = program.settings.limits.knee_shear_N
    path = ProgramPath(program.designed.cycle)
    straight = relaxed_hold_force(knee, path.state(0.0)[0], zero, zero, polish=True)
    assert straight.shear_N > limit
    bent = [
        path.state(t)[0]
        for t in np.linspace(0.0, program.designed.cycle.period, 9)
        if path.state(t)[0][1] > 15.0 * DEG
    ]
    assert len(bent) >= 3
    for q in bent:
        hold = relaxed_hold_force(knee, q, zero, zero, polish=True)
        assert hold.state is not None
        full = knee.table.posture.copy()
        full[joints] = q
        plate = knee.kinematics.frame(full).axes.T @ hold.moment_N_m
        prepared = knee.prepare(q, zero, zero)
        supplied = (prepared.demand0 + prepared.demand_slope @ hold.force_N - plate)[joints]
        arms = prepared.arms[joints]
        passive = arms @ prepared.lo
        np.testing.assert_allclose(supplied, passive, atol=1e-6)
        # its shear is the model's at that force and moment, and smaller than the design's
        # own force would give the relaxed leg
        assert hold.shear_N <= limit
        assert np.linalg.norm(hold.force_N) <= program.settings.robot.max_force_N


@pytest.fixture(scope="module")
def lowered(program, knee, start_s):
    """A stop request held 0.3 s, then lowered at 40 deg/s, with the simulated leg's shear."""
    online = OnlineSettings(hold_s=0.3, descent_speed_deg_s=40.0)
    scenario = make_scenario("stop_request", program.designed.cycle.period, seed=0)
    corrector = Corrector(program, online, knee=knee, start_s=start_s)
    return simulate(
        program,
        [scenario],
        3.5,
        start_s=start_s,
        correctors=[corrector],
        actual_shear=True,
    )[0]


def test_a_stop_holds_then_lowers_the_leg_within_the_limits(program, knee, lowered) -> None:
    log = lowered
    states = [e.state for e in log.events]
    assert states[:3] == [State.SAFE_STOP, State.HOLDING, State.LOWERING], log.events
    lowering = np.array([s is State.LOWERING for s in log.state])
    assert lowering.any() and log.state[-1] is State.HOLDING
    assert np.abs(log.qd_command[lowering]).max() <= 40.0 * DEG
    limit = program.settings.limits.knee_shear_N
    # the simulated leg's shear stays within the limit in the hold, through the descent and
    # in the hold where it ends (the descent stops where the relaxed hold is no longer
    # certified, above the straight leg: docs/method.md, section 17)
    still = np.array([s in (State.HOLDING, State.LOWERING) for s in log.state])
    assert np.isfinite(log.knee_shear_actual_N[still]).all()
    assert np.nanmax(log.knee_shear_actual_N[still]) <= limit + ACTUAL_TOLERANCE_N
    assert np.nanmax(log.knee_shear_command_N[lowering]) <= limit
    # lowered toward the start posture on the bed: no joint moves away from it
    rest = np.array(program.settings.exercise.posture_rad())[knee.table.joint_index]
    start = log.q_command[np.argmax(lowering)]
    assert np.all(np.abs(log.q_command[-1] - rest) <= np.abs(start - rest) + 1e-9)
    assert np.abs(log.q_command[-1] - start).max() > 1.0 * DEG


RELEASE_WINDOW_S = 0.01
"""Window over which the commanded force's rate of change is judged (s): short against the
leg's response under the stiff hold (a shank and foot of ~4 kg on 20 kN/m: a natural period of
~0.09 s), long against the control period, over which the hold redesigned at every step of
the descent may catch up with the posture by a fraction of a newton."""


def test_the_force_changes_continuously_through_the_stop_and_descent(lowered) -> None:
    """No sudden release: through the stop's ramp, the hold and the descent the commanded force
    never changes faster, over :data:`RELEASE_WINDOW_S`, than the stop's own ramp could change
    it: the whole span of the forces commanded through the stop (the diagonal of their
    bounding box, at least the ramp's change) over ``force_ramp_s``, the ramp's shortest
    duration.  The ramp itself is exactly within it; a release of a tenth of the held force
    in a window is not."""
    log = lowered
    assert State.LOWERING in log.state
    first = int(np.argmax([s in STOPPING for s in log.state]))
    force = log.force_command_N[first - 1 :]
    dt = float(log.time_s[1] - log.time_s[0])
    window = max(1, round(RELEASE_WINDOW_S / dt))
    span = float(np.linalg.norm(np.ptp(force, axis=0)))
    change = np.linalg.norm(force[window:] - force[:-window], axis=1)
    ramp_s = OnlineSettings(hold_s=0.3, descent_speed_deg_s=40.0).force_ramp_s
    assert change.max() <= span * window * dt / ramp_s + 1e-9
    assert span > 10.0  # the hold carries the leg: the criterion is not vacuous


def test_a_ride_out_goes_on_only_for_a_small_excess_within_its_time(program, knee, start_s):
    """``ride_out_s`` (off by default): a correction just over the limit is ridden out, logged,
    for at most ``ride_out_s``; a larger excess, a force over the robot's limit, or a ride-out
    past its time is not."""
    limit, max_force = program.settings.limits.knee_shear_N, program.settings.robot.max_force_N

    def failed(excess: float, force: float = 10.0) -> ForceCorrection:
        f = np.array([force, 0.0, 0.0])
        return ForceCorrection(f, (limit + excess,), (None,), True, False, "over the limit")

    assert not Corrector(program, knee=knee, start_s=start_s)._ride_out(start_s, failed(0.1))
    online = OnlineSettings(ride_out_s=0.3, ride_out_excess_N=0.5)
    corrector = Corrector(program, online, knee=knee, start_s=start_s)
    t = start_s + 0.01
    assert not corrector._ride_out(t, failed(0.6))
    assert not corrector._ride_out(t, failed(0.1, force=max_force + 1.0))
    assert not corrector.events
    assert corrector._ride_out(t, failed(0.1))
    assert corrector.state is State.CORRECTING
    assert corrector.events[-1].reason.startswith("riding out a predicted knee shear 0.10 N")
    assert corrector._ride_out(t + 0.299, failed(0.5))
    assert not corrector._ride_out(t + 0.301, failed(0.1))
    assert len(corrector.events) == 1  # logged once, when the ride-out began


class PausedAt(Corrector):
    """A corrector that pauses at ``pause_at_s`` (s) as if its correction had failed there."""

    pause_at_s = math.inf

    def _step(self, t: float, measured: Measurement) -> Command:
        command = super()._step(t, measured)
        if self.state is State.TRACKING and t >= self.pause_at_s:
            self.pause_at_s = math.inf
            return self._pause_or_stop(t, "a correction that failed (test)")
        return command


@pytest.fixture(scope="module")
def paused(program, knee, start_s):
    """A nominal run whose corrector pauses 0.1 s after the start, with the simulated leg's
    shear."""
    corrector = PausedAt(program, knee=knee, start_s=start_s)
    corrector.pause_at_s = start_s + 0.1
    scenario = make_scenario("nominal", program.designed.cycle.period, seed=0)
    return simulate(
        program, [scenario], 2.5, start_s=start_s, correctors=[corrector], actual_shear=True
    )[0], corrector


def test_a_pause_rests_certified_then_rejoins_the_program(program, paused) -> None:
    """A pause comes to rest, its commanded state certified within the limit throughout, waits
    until the leg has settled there, and rejoins the program along a blend from rest, the
    program having waited for it; the commanded motion stays within the limits."""
    log, corrector = paused
    online = corrector.online
    states = [e.state for e in log.events]
    assert states[:3] == [State.PAUSED, State.CORRECTING, State.TRACKING], log.events
    assert log.state[-1] is State.TRACKING
    pausing = np.array([s is State.PAUSED for s in log.state])
    limit = program.settings.limits.knee_shear_N
    assert np.all(log.knee_shear_command_N[pausing] <= limit)
    begin, resume = log.events[0].t_s, log.events[1].t_s
    assert 0.0 < resume - begin <= online.pause_max_s
    assert log.events[1].reason.startswith("resuming after a pause")
    # the rejoin starts at rest, from a leg settled at the pause's posture
    first = int(np.flatnonzero(pausing)[-1]) + 1
    assert log.state[first] is State.CORRECTING
    np.testing.assert_allclose(log.qd_command[first], 0.0, atol=1e-12)
    assert np.abs(log.qd_estimate[first]).max() <= online.pause_settle_rad_s
    # the program waited at least as long as the pause (a rejoin may wait more, never less)
    assert log.program_delay_s[-1] >= resume - begin - 1e-9
    speed = program.settings.limits.max_speed_deg_s * DEG
    assert np.abs(log.qd_command).max() <= speed
    assert np.abs(log.qdd_command).max() <= online.max_acceleration_deg_s2 * DEG
    # the force changes continuously into and out of the pause
    assert np.abs(np.diff(log.force_command_N, axis=0)).max() < 2.0
    assert np.nanmax(log.knee_shear_actual_N) <= limit + ACTUAL_TOLERANCE_N


def test_without_pauses_a_failed_correction_stops(program, knee, start_s) -> None:
    corrector = PausedAt(program, OnlineSettings(pause_max_s=0.0), knee=knee, start_s=start_s)
    corrector.pause_at_s = start_s + 0.05
    scenario = make_scenario("nominal", program.designed.cycle.period, seed=0)
    simulate(program, [scenario], 0.1, start_s=start_s, correctors=[corrector])
    assert [e.state for e in corrector.events][:1] == [State.SAFE_STOP]
    assert corrector.events[0].reason == "a correction that failed (test)"


def test_bad_online_settings_are_config_errors_naming_the_field(program, knee) -> None:
    from rehabplan.errors import ConfigError
    from rehabplan.online.settings import online_settings

    for values, field in (
        ({"hold_stiffness_N_m": -1.0}, "hold_stiffness_N_m"),
        ({"descent_speed_deg_s": 0.0}, "descent_speed_deg_s"),
        ({"hold_s": -0.5}, "hold_s"),
        ({"ride_out_s": -0.1}, "ride_out_s"),
        ({"ride_out_excess_N": 6.0}, "ride_out_excess_N"),
        ({"rejoin_window_s": -1.0}, "rejoin_window_s"),
        ({"rejoin_step_s": 0.0}, "rejoin_step_s"),
        ({"pause_max_s": -1.0}, "pause_max_s"),
        ({"pause_settle_rad_s": 0.0}, "pause_settle_rad_s"),
        ({"recovery_margin_N": -0.5}, "recovery_margin_N"),
        ({"recovery_settle_s": -1.0}, "recovery_settle_s"),
        ({"torque_deviation_N_m": -0.1}, "torque_deviation_N_m"),
    ):
        with pytest.raises(ConfigError, match=field):
            online_settings(values)
    with pytest.raises(ConfigError, match="descent_speed_deg_s"):
        Corrector(
            program,
            OnlineSettings(descent_speed_deg_s=program.settings.limits.max_speed_deg_s + 1.0),
            knee=knee,
        )
    with pytest.raises(ConfigError, match="recovery_margin_N"):
        Corrector(
            program,
            OnlineSettings(recovery_margin_N=program.settings.limits.knee_shear_N),
            knee=knee,
        )
    with pytest.raises(ConfigError, match="online_margin_N"):
        settings_from_dict({"robot": {"online_margin_N": 24.5}})


def test_the_corrector_reads_model_settings_and_plan_from_the_program_alone(
    program, knee, start_s
) -> None:
    """``Corrector(program)`` takes the model, settings and evaluation from the one program (no
    copies that could disagree); the conventional exercise has no plan to correct."""
    from rehabplan.errors import ConfigError

    corrector = Corrector(program, knee=knee, start_s=start_s)
    assert corrector.settings is program.settings and corrector.evaluation is program.designed
    names = [program.model.dof_names[j] for j in corrector.joints]
    assert names == list(program.designed.plan.joints)
    assert corrector.shear_limit_N == program.settings.limits.knee_shear_N
    with pytest.raises(ConfigError, match="program: expected a designed Program"):
        Corrector(replace(program, designed=program.conventional), knee=knee)
    with pytest.raises(ConfigError, match="program: expected a designed Program"):
        Corrector(program.designed, knee=knee)  # type: ignore[arg-type]


# ---- perturbations over seeds on the demo program and a quick design ----------------------
SWEEP_SEEDS = (1,)
"""The CI's share of the seed sweep (seed 0 is the ``runs`` fixture's): one more seed on the
quick design, about half a minute; ``benchmarks/bench_online_sweep.py`` runs seeds 0–9 on
the demo program and the quick design."""


@pytest.mark.slow
@pytest.mark.parametrize("seed", SWEEP_SEEDS)
def test_perturbations_return_to_the_program_within_the_limit(program, knee, seed: int) -> None:
    """Each perturbation ends back in tracking, its commanded shear within the limit while
    moving and the simulated leg's own shear, outside the disturbance, within the limit + 2 N
    (issue 18's criterion; the seeds 0–9 test below runs it over ten seeds)."""
    limit = program.settings.limits.knee_shear_N
    logs = perturbation_sweep(program, [seed], knee=knee)
    nominal = dict(logs["nominal"])
    for name in PERTURBATIONS:
        for s, log in logs[name]:
            result = verdict(log, s, nominal[s])
            assert result.back, (name, result)
            assert result.command_peak_N <= limit, (name, result)
            assert result.meets(limit), (name, result)


FAULT_SEEDS = (1, 2, 3)
"""Seeds of the fault scenarios beyond the ``runs`` fixture's seed 0 (a few seconds each)."""


@pytest.mark.slow
@pytest.mark.parametrize("seed", FAULT_SEEDS)
def test_faults_over_seeds_end_held_within_the_limit(program, knee, seed: int) -> None:
    """Every fault stops within bounded time and ends held at rest with a constant force, the
    simulated leg's shear within the limit + 2 N through the hold."""
    period = program.designed.cycle.period
    scenarios = [make_scenario(n, period, seed=seed) for n in SCENARIOS]
    faults = [s for s in scenarios if s.kind is Kind.FAULT]
    start = faults[0].onset_s - LEAD_S
    limit = program.settings.limits.knee_shear_N
    for log in simulate(
        program, faults, FAULTED_S, start_s=start, seed=seed, knee=knee, actual_shear=True
    ):
        s = log.scenario
        stop, hold = log.first_time((State.SAFE_STOP,)), log.first_time((State.HOLDING,))
        assert stop is not None and s.onset_s - 1e-9 <= stop <= s.onset_s + STOP_CYCLES * 1e-3
        assert hold is not None and stop < hold <= s.onset_s + HOLD_S, s.name
        held = log.time_s >= hold
        assert all(x is State.HOLDING for x in np.array(log.state, dtype=object)[held])
        assert np.ptp(log.force_command_N[held], axis=0).max() == 0.0
        assert np.nanmax(log.knee_shear_actual_N[held]) <= limit + ACTUAL_TOLERANCE_N, s.name


SWEEP_ENV = "REHABPLAN_SWEEP"
"""Set (to anything) to run the seeds 0–9 sweep test (``make sweep``)."""


@pytest.fixture(scope="module")
def demo_program():
    from rehabplan.cli.design import DEMO_SEED
    from rehabplan.settings import Settings

    return design(PATIENT, Settings(), seed=DEMO_SEED)


@pytest.mark.slow
@pytest.mark.skipif(
    not os.environ.get(SWEEP_ENV),
    reason=f"about 5 min of CPU per program, beyond CI: `make sweep` (sets {SWEEP_ENV}); "
    "benchmarks/results/online_sweep.md has the last run",
)
@pytest.mark.parametrize("which", ["program", "demo_program"])
def test_perturbations_over_seeds_0_to_9_meet_the_issue_criterion(
    request: pytest.FixtureRequest, which: str
) -> None:
    """Issue 18, item 4, over seeds 0–9: at least 9 of 10 runs of each perturbation back in
    tracking with the simulated shear within the limit + 2 N outside the disturbance, and the
    commanded shear never over the limit (about 5 min of CPU per program; the benchmark
    reports it per run)."""
    program = request.getfixturevalue(which)
    limit = program.settings.limits.knee_shear_N
    logs = perturbation_sweep(program, range(10), reference=False)
    for name in PERTURBATIONS:
        results = [verdict(log, seed) for seed, log in logs[name]]
        assert sum(r.meets(limit) for r in results) >= 9, (name, results)
        for r in results:
            assert r.command_peak_N <= limit, r
