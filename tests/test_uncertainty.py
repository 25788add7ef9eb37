"""Model uncertainty: the sampler (zero spread is the nominal model, the draws have the
configured distribution), the probabilistic certificate (schema, certain outcomes, unbalanced
samples, reproducibility) and the command line's bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from uncertainty_setup import OFF, PATIENT, small_plan

import rehabplan as rp
from rehabplan.cli import main
from rehabplan.errors import ConfigError
from rehabplan.evaluation.context import Context
from rehabplan.model.passive import PASSIVE_KEYS
from rehabplan.robot.certificate import Envelope
from rehabplan.robot.resampling import program_samples, sample_times
from rehabplan.settings import LimitSettings, Settings, UncertaintySettings, settings_from_dict
from rehabplan.uncertainty.certificate import (
    MODEL_LIMITS,
    Program,
    certify_uncertain,
    clopper_pearson,
    evaluate_sample,
)
from rehabplan.uncertainty.sampling import (
    GROUPS,
    SLICES,
    draw,
    perturbed_model,
    spreads,
    uncertainty_file,
)
from rehabplan.units import DEG


def _states(n: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 1.0, n)[:, None]
    q = np.zeros((n, 7))
    q[:, 0] = 0.5 * np.sin(np.pi * t[:, 0])
    q[:, 3] = 0.7 * np.sin(np.pi * t[:, 0])
    qd = np.gradient(q, axis=0)
    return q, qd, np.gradient(qd, axis=0)


def test_zero_spread_gives_the_nominal_model(standard_model: rp.LegModel) -> None:
    zero = spreads(UncertaintySettings(**OFF))
    sampled = perturbed_model(standard_model, zero, draw(3, 1, zero.size)[0])
    a, b = standard_model.analyse(*_states()), sampled.analyse(*_states())
    for name in ("torques_without_force", "passive", "moment_arms", "f_max", "knee_pull"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(sampled.pcsa, standard_model.pcsa)


def test_draws_map_onto_the_configured_distribution(standard_model: rp.LegModel) -> None:
    spread = spreads(UncertaintySettings())
    raw = uncertainty_file()
    z = draw(7, 1, spread.size)[0]
    m = perturbed_model(standard_model, spread, z)
    nominal = standard_model.scaled.segments
    z_thigh = z[SLICES["segment_inertia"]][:3]
    thigh = m.scaled.segments["thigh"]
    sd = raw["segment_inertia"]
    assert thigh.mass_kg == pytest.approx(
        nominal["thigh"].mass_kg * math.exp(sd["mass_log_sd"] * z_thigh[0])
    )
    assert thigh.com_ratio == pytest.approx(
        nominal["thigh"].com_ratio + sd["com_ratio_sd"] * z_thigh[1]
    )
    assert m.scaled.inertia.mass[0] == pytest.approx(thigh.mass_kg)
    zm = z[SLICES["muscle_strength"]]
    mus = raw["muscle_strength"]
    i = 5
    expected = math.exp(
        mus["subject_log_sd"] * zm[0] + mus["group_log_sd"] * zm[1 + standard_model.group_of[i]]
    )
    assert m.pcsa[i] / standard_model.pcsa[i] == pytest.approx(expected)
    assert m.max_isometric_force[i] / standard_model.max_isometric_force[i] == pytest.approx(
        expected
    )
    offset = (m.data.tendon_angle_rad - standard_model.data.tendon_angle_rad) / DEG
    assert offset == pytest.approx(
        raw["patellar_tendon"]["angle_sd_deg"] * z[SLICES["patellar_tendon"]][0]
    )
    knee = PASSIVE_KEYS.index("knee")
    ratio = m.data.passive["knee"].k1 / standard_model.data.passive["knee"].k1
    assert math.log(ratio) == pytest.approx(
        raw["passive_stiffness"]["log_sd"] * z[SLICES["passive_stiffness"]][knee]
    )
    arms = m.moment_arms(_states()[0])
    ref = standard_model.moment_arms(_states()[0])
    assert np.allclose(arms, ref * m.moment_arm_scale)


def test_sampled_moments_match_the_spread(standard_model: rp.LegModel) -> None:
    """Over 2000 draws the log of the sampled PCSA of two muscles of different groups has the
    configured SD sqrt(subject² + group²) and correlation subject² / (subject² + group²)."""
    spread = spreads(UncertaintySettings())
    z = draw(11, 2000, spread.size)
    zm = z[:, SLICES["muscle_strength"]]
    g = standard_model.group_of
    i, j = 0, int(np.flatnonzero(g != g[0])[0])
    logs = np.stack(
        [
            spread.strength_subject_log_sd * zm[:, 0]
            + spread.strength_group_log_sd * zm[:, 1 + g[k]]
            for k in (i, j)
        ]
    )
    var = spread.strength_subject_log_sd**2 + spread.strength_group_log_sd**2
    # tolerance: 5 standard errors of an SD (sd / sqrt(2n)) and of a correlation (1 / sqrt(n))
    assert np.std(logs[0]) == pytest.approx(math.sqrt(var), rel=5 / math.sqrt(4000))
    assert np.corrcoef(logs)[0, 1] == pytest.approx(
        spread.strength_subject_log_sd**2 / var, abs=5 / math.sqrt(2000)
    )
    # a few sampled models: the realised PCSA ratio is exactly the draw's
    for row in z[:3]:
        m = perturbed_model(standard_model, spread, row)
        r = row[SLICES["muscle_strength"]]
        expected = (
            spread.strength_subject_log_sd * r[0] + spread.strength_group_log_sd * r[1 + g[i]]
        )
        assert math.log(m.pcsa[i] / standard_model.pcsa[i]) == pytest.approx(expected)


@pytest.mark.parametrize(
    ("values", "field"),
    [
        ({"uncertainty": {"moment_arms": -0.5}}, "uncertainty.moment_arms"),
        ({"uncertainty": {"bone_density": 1.0}}, "uncertainty.bone_density"),
    ],
)
def test_bad_settings_name_the_field(values: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        settings_from_dict(values)


def test_clopper_pearson() -> None:
    low, high = clopper_pearson(0, 10)
    assert low == 0.0 and high == pytest.approx(1.0 - 0.025**0.1)
    low, high = clopper_pearson(10, 10)
    assert high == 1.0 and low == pytest.approx(0.025**0.1)
    low, high = clopper_pearson(5, 10)
    assert low == pytest.approx(0.187086, abs=1e-6) and high == pytest.approx(0.812914, abs=1e-6)


def _program(shear_limit: float, uncertainty: UncertaintySettings) -> Program:
    """A small program: hip 0→20°, knee 0→30° over 4 s at 5 Hz, a constant 10 N force."""
    settings = Settings(limits=LimitSettings(knee_shear_N=shear_limit), uncertainty=uncertainty)
    model = rp.build_model(PATIENT)
    plan = small_plan()
    context = Context.build(model, settings)
    t = sample_times(plan.period, 5.0)
    force = np.tile([0.0, 0.0, 10.0], (t.size, 1))
    samples = program_samples(plan, context, t, force)
    return Program.build(model, settings, Envelope.build(model, settings), samples, 5.0)


QUIET = UncertaintySettings(
    **{**OFF, "segment_inertia": 1.0, "patellar_tendon": 1.0}, sensitivity_trajectories=2
)


def test_certificate_schema_and_certain_outcomes() -> None:
    safe = certify_uncertain(_program(2000.0, QUIET), samples=10, seed=4).record
    assert set(safe) == {"samples", "seed", "limits", "unbalanced_samples", "sensitivity"}
    assert safe["samples"] == 10 and safe["seed"] == 4 and safe["unbalanced_samples"] == 0
    shear = safe["limits"]["knee_shear_N"]
    assert set(shear) == {"limit", "p_exceed", "p_exceed_ci95", "quantiles"}
    assert set(shear["quantiles"]) == {"0.5", "0.95", "0.99"}
    assert shear["limit"] == 2000.0 and shear["p_exceed"] == 0.0
    assert shear["p_exceed_ci95"] == [0.0, pytest.approx(1.0 - 0.025**0.1)]
    q = shear["quantiles"]
    assert 0.0 < q["0.5"] <= q["0.95"] <= q["0.99"] < 2000.0
    assert set(safe["sensitivity"]["knee_shear_N"]) == set(GROUPS)
    sens = safe["sensitivity"]["knee_shear_N"]
    assert sens["muscle_strength"] == 0.0 and sens["patellar_tendon"] > 0.0
    unsafe = certify_uncertain(_program(q["0.5"] / 10.0, QUIET), samples=10, seed=4).record
    assert unsafe["limits"]["knee_shear_N"]["p_exceed"] == 1.0
    assert unsafe["limits"]["robot_force_N"]["p_exceed"] == 0.0
    json.dumps(safe, allow_nan=False)


def test_unbalanced_samples_count_as_exceeding() -> None:
    """Muscles ten times as variable as published: some sampled patients cannot hold the leg;
    each of them exceeds every model-dependent limit and has no finite quantile value."""
    weak = UncertaintySettings(**{**OFF, "muscle_strength": 10.0}, sensitivity_trajectories=2)
    record = certify_uncertain(_program(2000.0, weak), samples=10, seed=2).record
    n_bad = record["unbalanced_samples"]
    assert n_bad > 0
    for name in MODEL_LIMITS:
        assert record["limits"][name]["p_exceed"] * 10 >= n_bad
    assert record["limits"]["knee_shear_N"]["quantiles"]["0.99"] is None


def test_reproducible_by_seed() -> None:
    program = _program(2000.0, QUIET)
    a = certify_uncertain(program, samples=10, seed=5)
    b = certify_uncertain(program, samples=10, seed=5)
    c = certify_uncertain(program, samples=10, seed=6)
    assert a.record == b.record
    assert np.array_equal(a.peak_shear_N, b.peak_shear_N)
    assert not np.array_equal(a.peak_shear_N, c.peak_shear_N)


@pytest.mark.parametrize(
    ("args", "toml", "field"),
    [
        (["--samples", "5"], None, "samples"),
        ([], "[uncertainty]\nmuscle_strength = -1.0\n", "uncertainty.muscle_strength"),
        ([], "[uncertainty]\nbone = 1.0\n", "uncertainty.bone"),
    ],
)
def test_cli_bad_input_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture, args: list[str], toml: str | None, field: str
) -> None:
    if toml is not None:
        (tmp_path / "s.toml").write_text(toml, encoding="utf-8")
        args = args + ["--settings", str(tmp_path / "s.toml")]
    assert main(["certify", str(tmp_path), *args]) == 2
    assert field in capsys.readouterr().err.replace("\n", "")
    assert not (tmp_path / "certificate_uncertainty.json").exists()


@pytest.mark.slow
def test_dask_gives_the_local_result() -> None:
    distributed = pytest.importorskip("distributed")
    from rehabplan.uncertainty.certificate import dask_mapper

    program = _program(2000.0, QUIET)
    local = certify_uncertain(program, samples=10, seed=8)
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        remote = certify_uncertain(program, samples=10, seed=8, mapper=dask_mapper(client))
    assert remote.record == local.record


def test_cli_writes_the_certificate_files(tmp_path: Path) -> None:
    from test_safety_export import hand_built_program

    from rehabplan.io.outputs import write_program_outputs

    folder = write_program_outputs(hand_built_program(), tmp_path / "design", figures=False)
    (tmp_path / "u.toml").write_text(
        "[uncertainty]\nmuscle_strength = 0.0\nmoment_arms = 0.0\nsensitivity_trajectories = 2\n",
        encoding="utf-8",
    )
    args = ["certify", str(folder), "--samples", "10", "--seed", "3"]
    assert main([*args, "--settings", str(tmp_path / "u.toml")]) == 0
    record = json.loads((folder / "certificate_uncertainty.json").read_text(encoding="utf-8"))
    assert record["samples"] == 10 and record["seed"] == 3
    assert record["limits"]["knee_shear_N"]["limit"] == 66.0
    assert record["sensitivity"]["knee_shear_N"]["moment_arms"] == 0.0
    for name in ("uncertainty_shear.png", "uncertainty_sensitivity.png"):
        assert (folder / name).stat().st_size > 0


def test_sampled_model_equals_rescaling_the_sampled_data(standard_model: rp.LegModel) -> None:
    """The sampler keeps the nominal skeleton: its model is what scale_model gives for the
    sampled segments and data."""
    from rehabplan.model.scaling import scale_model

    spread = spreads(Settings().uncertainty)
    model = perturbed_model(standard_model, spread, draw(3, 1, spread.size)[0])
    rebuilt = scale_model(model.data, model.patient, model.scaled.segments)
    np.testing.assert_allclose(model.scaled.pcsa, rebuilt.pcsa, rtol=1e-13)
    np.testing.assert_allclose(model.scaled.muscles.f0, rebuilt.muscles.f0, rtol=1e-13)
    np.testing.assert_allclose(model.scaled.muscles.l_opt, rebuilt.muscles.l_opt, rtol=1e-13)
    for name in ("mass", "com", "inertia"):
        np.testing.assert_allclose(
            getattr(model.scaled.inertia, name), getattr(rebuilt.inertia, name), rtol=1e-13
        )


def test_reused_geometry_gives_the_same_analysis(standard_model: rp.LegModel) -> None:
    """A sampled model analysed on the nominal model's motion geometry: the same analysis; a
    geometry of other joint angles is not reused."""
    spread = spreads(Settings().uncertainty)
    model = perturbed_model(standard_model, spread, draw(4, 1, spread.size)[0])
    q, qd, qdd = _states()
    geometry = standard_model.motion_geometry(q)
    fresh = model.analyse(q, qd, qdd)
    for reuse in (geometry, standard_model.motion_geometry(q + 0.01)):
        reused = model.analyse(q, qd, qdd, geometry=reuse)
        for name in ("torques_without_force", "moment_arms", "f_max", "knee_pull", "knee_inertial"):
            np.testing.assert_allclose(
                getattr(reused, name), getattr(fresh, name), rtol=1e-12, atol=1e-12
            )


def test_certificate_fast_path_matches_the_plain_certificate() -> None:
    """Reused geometry changes no limit's margin beyond the static optimisation's
    tolerance."""
    from rehabplan.robot.safety import certify_samples

    program = _program(2000.0, QUIET)
    spread = spreads(program.settings.uncertainty)
    model = perturbed_model(program.model, spread, draw(1, 1, spread.size)[0])
    context = Context.build(model, program.settings)
    plain = certify_samples(program.samples, context, program.envelope, rate_hz=5.0)
    fast = certify_samples(
        program.samples,
        context,
        program.envelope,
        rate_hz=5.0,
        geometry=program.geometry,
    )
    for a, b in zip(plain.checks, fast.checks, strict=True):
        assert a.name == b.name and a.passed == b.passed
        assert b.min_margin == pytest.approx(a.min_margin, rel=1e-6, abs=1e-6)


def test_stopping_at_the_proof_gives_the_least_squares_outcome() -> None:
    """The certificate's samples stop an infeasible frame at the proof: every sample's peaks,
    exceedances and balance are those of the full least-squares solve; an unbalanced sample's
    Morris response is only defined with the least-squares forces."""
    weak = UncertaintySettings(**{**OFF, "muscle_strength": 10.0}, sensitivity_trajectories=2)
    program = _program(2000.0, weak)
    spread = spreads(weak)
    unbalanced = 0
    for z in draw(2, 10, spread.size):
        full = evaluate_sample(program, spread, z, least_squares=True)
        fast = evaluate_sample(program, spread, z, least_squares=False)
        assert fast.unbalanced == full.unbalanced and fast.exceeded == full.exceeded
        assert fast.peaks == pytest.approx(full.peaks, rel=1e-9, abs=1e-9)
        unbalanced += full.unbalanced
        if full.unbalanced:
            assert np.isfinite(full.raw_shear_N) and fast.raw_shear_N == math.inf
        else:
            assert fast.raw_shear_N == pytest.approx(full.raw_shear_N, rel=1e-9)
    assert unbalanced > 0
