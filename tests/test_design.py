"""The design search end to end: reproducibility, constraints at every sample, CLI outcomes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import rehabplan as rp
from rehabplan.cli import main
from rehabplan.designer import design
from rehabplan.search_grid import SAFETY
from rehabplan.settings import settings_from_dict

pytestmark = pytest.mark.slow  # every test here runs a design

QUICK = {
    "ga": {"population_size": 16, "max_generations": 4},
    "exercise": {"samples_per_cycle": 32, "search_samples_per_cycle": 32},
    "search": {"period_s": [6.0, 10.0], "force_N": [0.0, 20.0]},
}
"""A quick search whose plans are mostly feasible: long periods (no speed limit binds) and
small initial forces (the muscles can balance them), searched on the grid the program is
evaluated on (no finalist lost between grids).  With these settings seeds 0 to 11 all found a
feasible plan (measured when they were chosen); the tests run several, none picked."""
QUICK_TOML = (
    "[ga]\npopulation_size = 16\nmax_generations = 4\n"
    "[exercise]\nsamples_per_cycle = 32\nsearch_samples_per_cycle = 32\n"
    "[search]\nperiod_s = [6.0, 10.0]\nforce_N = [0.0, 20.0]\n"
)
SEEDS = (0, 1, 2)


@pytest.fixture(scope="module", params=SEEDS)
def program(request: pytest.FixtureRequest):
    return design(
        rp.Patient(1.75, 70.0), settings_from_dict(QUICK), optimizer="ga", seed=request.param
    )


def test_designed_plan_meets_every_limit_at_every_sample(program) -> None:
    ev = program.designed
    s = program.settings
    assert ev.feasible and all(v >= 0 for v in ev.margins.values())
    assert ev.knee.shear_magnitude_N.max() <= s.limits.knee_shear_N + 1e-9
    assert np.linalg.norm(ev.f_ext, axis=1).max() <= s.robot.max_force_N
    assert np.abs(ev.qd).max() <= np.radians(s.limits.max_speed_deg_s) + 1e-9
    assert ev.q[:, 0].min() >= -1e-12 and ev.q[:, 3].min() >= -1e-12
    assert ev.muscle_feasible.all()
    # the conventional exercise is reported, not constrained: its shear exceeds the limit
    assert program.conventional.knee.shear_magnitude_N.max() > s.limits.knee_shear_N


def test_same_seed_same_program_byte_for_byte(program, tmp_path: Path) -> None:
    again = design(
        rp.Patient(1.75, 70.0), settings_from_dict(QUICK), optimizer="ga", seed=program.seed
    )
    first = json.dumps(program.to_dict(), sort_keys=True)
    assert json.dumps(again.to_dict(), sort_keys=True) == first
    np.testing.assert_array_equal(again.designed.f_ext, program.designed.f_ext)


@pytest.mark.parametrize("seed", SEEDS[:1])
def test_cli_design_writes_the_documented_files(tmp_path: Path, seed: int) -> None:
    settings = tmp_path / "quick.toml"
    settings.write_text(QUICK_TOML)
    out = tmp_path / "design"
    assert (
        main(
            [
                "design",
                "--optimizer",
                "ga",
                "--settings",
                str(settings),
                "--seed",
                str(seed),
                "--out",
                str(out),
                "--no-figures",
            ]
        )
        == 0
    )
    names = {p.name for p in out.iterdir()}
    assert {
        "program.json",
        "comparison.json",
        "trajectory.csv",
        "foot.csv",
        "muscle_forces.csv",
        "knee_loads.csv",
    } <= names
    header = (out / "knee_loads.csv").read_text().splitlines()[0]
    assert header == "time_s,knee_compression_N,knee_shear_ap_N,knee_shear_ml_N,knee_shear_N"
    assert (
        (out / "foot.csv")
        .read_text()
        .startswith("time_s,foot_x_m,foot_y_m,foot_z_m,force_x_N,force_y_N,force_z_N")
    )
    traj = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert (
        traj[:4] == ["time_s", "hip_flexion_rad", "hip_flexion_rad_s", "hip_flexion_rad_s2"]
        and len(traj) == 22
        and len((out / "trajectory.csv").read_text().splitlines()) == 1 + 32
    )
    comparison = json.loads((out / "comparison.json").read_text())
    for key in (
        "eta",
        "peak_knee_shear_N",
        "E",
        "E_f",
        "E_theta",
        "E_tau",
        "peak_rectus_femoris_N",
        "peak_vasti_N",
    ):
        assert np.isfinite(comparison["designed"][key]) and np.isfinite(
            comparison["conventional"][key]
        )
    record = json.loads((out / "program.json").read_text())
    assert (
        record["seed"] == seed
        and len(record["model_file_sha256"]) == 64
        and record["feasible"] is True
    )


def test_cli_infeasible_exits_3_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    settings = tmp_path / "strict.toml"
    settings.write_text(
        QUICK_TOML
        + "[limits]\nknee_shear_N = 0.6\n[robot]\nshear_margin_N = 0.5\nonline_margin_N = 0.0\nmax_force_N = 5.0\n"
    )
    out = tmp_path / "design"
    assert (
        main(["design", "--optimizer", "ga", "--settings", str(settings), "--out", str(out)]) == 3
    )
    assert "no plan satisfies every constraint" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_paper_settings_design_for_the_standard_adult(tmp_path: Path) -> None:
    # The paper's GA (population 100, its stopping rule) on the 175 cm / 70 kg adult; seed 1
    # (the demo's) stops by the paper's rule at generation 13 (other seeds climb for longer).
    program = design(rp.Patient(1.75, 70.0), optimizer="ga", seed=1)
    comparison = program.comparison()
    designed, conventional = comparison["designed"], comparison["conventional"]
    assert program.designed.feasible
    assert designed["peak_knee_shear_N"] <= 25.0 + 1e-9 < conventional["peak_knee_shear_N"]
    assert designed["eta"] > conventional["eta"]  # the paper: 28 % vs 21 %
    print(
        f"designed eta {designed['eta']:.3f} shear {designed['peak_knee_shear_N']:.1f} N; "
        f"conventional eta {conventional['eta']:.3f} shear {conventional['peak_knee_shear_N']:.1f} N"
    )


def test_search_evidence_lists_improvements_and_each_restarts_best() -> None:
    from rehabplan.design_evidence import search_evidence
    from rehabplan.search import GenerationRecord, SearchResult

    rows = [(0, 5.0, 0.3), (0, 10.0, 0.0), (0, 8.0, 0.0), (1, 9.0, 0.0), (1, 12.0, 0.0), (2, 1, 1)]
    history = tuple(
        GenerationRecord(g + 1, e, v, None, 0.5, 10 * (g + 1), 0.0, restart=r)
        for g, (r, e, v) in enumerate(rows)
    )
    result = SearchResult(("x",), np.zeros(1), 12.0, 0.0, history, 60, "done", False, 0, None)
    finalists = [{"E_search_grid": 12.1, "E_dense": 12.0, "feasible_dense": True}]
    evidence = search_evidence(result, finalists)
    assert evidence["best_E"] == 12.0 and evidence["finalists"] == finalists
    assert evidence["improvements"] == [
        {"generation": 2, "evaluations": 20, "restart": 0, "E": 10.0},
        {"generation": 5, "evaluations": 50, "restart": 1, "E": 12.0},
    ]
    assert evidence["restarts"] == [
        {"restart": 0, "best_E": 10.0, "generations": 3},
        {"restart": 1, "best_E": 12.0, "generations": 2},
        {"restart": 2, "best_E": None, "generations": 1},
    ]
    json.dumps(evidence)  # plain JSON values


def test_convergence_needs_a_small_polish_gain_and_a_restart_that_did_not_help() -> None:
    from rehabplan.design_evidence import convergence

    def evidence(polish_gain: float, restart_gain: float | None) -> dict:
        return {"polish": {"polish_gain": polish_gain, "restart_gain": restart_gain}}

    done = convergence(evidence(5e-4, -2e-4))
    assert done["converged"] and done["polish_gain"] == 5e-4 and done["restart_gain"] == -2e-4
    assert not convergence(evidence(2e-3, 0.0))["converged"]  # the polish still gained
    assert not convergence(evidence(0.0, 0.05))["converged"]  # the restart gained
    assert not convergence(evidence(0.0, None))["converged"]  # no restart to confirm it
    moved = evidence(5e-4, -2e-4)
    moved["polish"]["motion_gain"] = 4e-3  # the motion stage's last pass still gained
    assert not convergence(moved)["converged"] and convergence(moved)["motion_gain"] == 4e-3
    assert convergence(evidence(5e-4, -2e-4))["motion_gain"] is None  # no motion stage


@pytest.mark.parametrize("seed", SEEDS[:2])
def test_cmaes_design_is_reproducible_and_records_its_polish(seed: int) -> None:
    quick = {
        "cmaes": {
            "max_evaluations": 80,
            "initial_samples": 30,
            "polish_max_evaluations": 40,
            "polish_ridge_max_evaluations": 40,
            "force_restarts": 2,
            "force_scan": [4, 8, 5],  # coarse: what is asserted holds for any scan
            "motion_scan_levels": 6,
            "motion_scan_force": [3, 3, 2],
            "motion_scan_starts": 2,
        },
        "exercise": {"samples_per_cycle": 64, "search_samples_per_cycle": 32},
        "search": QUICK["search"],
    }
    runs = [
        design(rp.Patient(1.75, 70.0), settings_from_dict(quick), optimizer="cmaes", seed=seed)
        for _ in range(2)
    ]
    first, again = (json.dumps(p.to_dict(), sort_keys=True) for p in runs)
    assert first == again
    search = runs[0].to_dict()["search"]
    polish = search["polish"]
    assert polish["E_polished"] >= polish["E_unpolished"] and runs[0].designed.feasible
    # the last polish stage that passes the exact re-evaluation and the rate certificate
    assert runs[0].designed.indices.E == polish["E_kept"]
    if not polish["kept"]:
        assert polish["E_kept"] == pytest.approx(polish["E_unpolished"], rel=1e-9)
    slack = 1e-9 * abs(polish["E_polished"])
    assert polish["E_unpolished"] - slack <= polish["E_kept"] <= polish["E_polished"] + slack
    names = [r["stage"] for r in polish["refused"]]
    assert polish["kept_stage"] not in names and len(set(names)) == len(names)
    assert polish["kept"] or search["rate_certificate"]["passed"]
    assert polish["kept"] == (polish["kept_stage"] is not None)
    assert polish["method"].startswith("compass+cobyqa+compass") and polish["evaluations"] > 0
    assert polish["method"].endswith("then the motion stage")  # on here, off by default
    assert 1 <= len(polish["restarts"]) <= 2  # cmaes.force_restarts
    # the motion stage: one pass (cmaes.motion_scan_rounds), its polished levels never above
    # the program's polished E, the pass's gain the one the verdict reads
    (motion,) = polish["motion"]
    (scan,) = motion["scans"]
    assert scan["parameter"] == "alpha_hip_flexion_rad" and len(scan["levels"]) <= 6
    assert len(scan["polished"]) == min(2, len(scan["levels"]))
    assert all(p["E_polished"] <= polish["E_polished"] + slack for p in scan["polished"])
    assert motion["gain"] >= 0.0 and motion["evaluations"] >= 6 * 18
    verdict = search["convergence"]
    assert verdict["restart_gain"] == polish["restarts"][-1]["gain"]
    assert verdict["motion_gain"] == motion["gain"]
    assert verdict["converged"] == (
        verdict["polish_gain"] < 1e-3
        and verdict["restart_gain"] is not None
        and verdict["restart_gain"] < 1e-3
        and verdict["motion_gain"] < 1e-3
    )
    assert all(f["feasible_dense"] for f in search["finalists"])
    rate = search["rate_certificate"]  # recorded whether or not this coarse design passes it
    assert rate["rate_hz"] == 2000.0 and rate["passed"] == (rate["failed"] == [])
    # a fixed search grid is recorded as chosen without probes
    assert search["search_grid"] == {
        "samples": 32,
        "probes": 0,
        "draws": 0,
        "E_floor_N_s": None,
        "safety": SAFETY,
        "tried": [],
    }


def test_a_refused_polish_stage_falls_back_to_the_stage_before_it(monkeypatch) -> None:
    import rehabplan.designer as designer
    from rehabplan.evaluation.plans import evaluate_plans
    from rehabplan.exercise.plan import plan_space
    from rehabplan.model.leg import build_model

    settings = settings_from_dict(QUICK)
    model = build_model(rp.Patient(1.75, 70.0))
    space = plan_space(model, settings)
    x = space.lower + (space.upper - space.lower) * np.random.default_rng(0).random(
        (160, space.size)
    )
    feasible = [e for e in evaluate_plans(space.plans(x), model, settings) if e.feasible]
    assert len(feasible) >= 4  # a precondition: a quarter of QUICK's plans are feasible
    start, *better = sorted(feasible, key=lambda e: e.indices.E)[-4:]
    stages = [
        (name, space.vector(e.plan), e.indices.E)
        for name, e in zip(designer.STAGES, better, strict=True)
    ][::-1]  # best first, as the polish returns them
    refused = [stages[0][1]]  # the last stage's plan fails its rate certificate

    class Verdict:  # the rate certificate's verdict alone (the coarse QUICK grid fails it)
        def __init__(self, passed: bool) -> None:
            self.passed = passed

    def certify(evaluation, *args):
        x = space.vector(evaluation.plan)
        return Verdict(not any(np.allclose(x, r, rtol=0, atol=1e-12) for r in refused))

    monkeypatch.setattr(designer, "certify_design", certify)
    passed = Verdict(True)
    kept, certificate, record = designer._first_passing(
        stages, (start, passed), space, model, settings
    )
    assert record["kept"] and record["kept_stage"] == stages[1][0]
    assert certificate.passed and kept.feasible
    assert np.allclose(space.vector(kept.plan), stages[1][1], rtol=0, atol=1e-12)
    assert [r["stage"] for r in record["refused"]] == [stages[0][0]]
    # every stage refused: the unpolished plan when its certificate passed
    refused += [s[1] for s in stages]
    kept, certificate, record = designer._first_passing(
        stages, (start, passed), space, model, settings
    )
    assert kept is start and not record["kept"] and len(record["refused"]) == 3


def test_force_scan_keeps_the_motion_and_spans_the_force_box() -> None:
    from rehabplan.designer import FORCE, force_scan
    from rehabplan.exercise.plan import plan_space
    from rehabplan.model.leg import build_model

    settings = settings_from_dict({})
    space = plan_space(build_model(rp.Patient(1.75, 70.0)), settings)
    x = space.lower + 0.3 * (space.upper - space.lower)
    levels = (3, 4, 2)
    plans = force_scan(space, x, levels)
    k = [space.names.index(name) for name in FORCE]
    motion = [i for i in range(space.size) if i not in k]
    assert plans.shape == (24, space.size)
    assert np.array_equal(plans[:, motion], np.repeat(x[None, motion], 24, axis=0))
    assert np.all(plans >= space.lower) and np.all(plans <= space.upper)
    for i, m in zip(k, levels, strict=True):  # each level once per cell of its range
        values = np.unique(plans[:, i])
        cells = np.floor((values - space.lower[i]) / (space.upper[i] - space.lower[i]) * m)
        assert len(values) == m and np.array_equal(cells, np.arange(m))
    assert np.all(plans[:, k[0]] > 0.0)  # never the zero force, whose direction is arbitrary


def test_motion_scan_moves_one_parameter_over_its_range_and_the_force_near_the_plan() -> None:
    from rehabplan.designer import FORCE, motion_scan
    from rehabplan.exercise.plan import plan_space
    from rehabplan.model.leg import build_model

    settings = settings_from_dict({})
    space = plan_space(build_model(rp.Patient(1.75, 70.0)), settings)
    x = space.lower + 0.3 * (space.upper - space.lower)
    x[space.names.index("initial_force_rz_rad")] = np.deg2rad(170.0)  # near the box's seam
    name, levels, force_levels = "alpha_hip_flexion_rad", 6, (3, 5, 2)
    plans = motion_scan(space, x, name, levels, force_levels)
    i, k = space.names.index(name), [space.names.index(f) for f in FORCE]
    kept = [j for j in range(space.size) if j != i and j not in k]
    assert plans.shape == (levels, 30, space.size)
    assert np.all(plans >= space.lower) and np.all(plans <= space.upper)
    assert np.array_equal(plans[..., kept], np.broadcast_to(x[kept], (levels, 30, len(kept))))
    values = plans[:, 0, i]  # one value per block, each in its own cell of the range
    assert np.all(plans[..., i] == values[:, None])
    cells = np.floor((values - space.lower[i]) / (space.upper[i] - space.lower[i]) * levels)
    assert np.array_equal(cells, np.arange(levels))
    forces = plans[0][:, k]  # the same forces at every level, around the plan's own
    assert np.array_equal(plans[..., k], np.broadcast_to(forces, (levels, 30, 3)))
    assert np.isclose(np.median(forces[:, 0]), x[k[0]])
    turn = np.angle(np.exp(1j * (forces[:, 1] - x[k[1]])))  # about z, across the seam
    assert np.max(np.abs(turn)) <= np.deg2rad(30.0) + 1e-12 and np.any(forces[:, 1] < 0.0)
