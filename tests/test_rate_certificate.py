"""The design-time certificate: a program it passes exports at every robot rate, its bound
covers the phases between its samples, and a design it refuses is infeasible."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_safety_export import make_design_folder

from rehabplan.evaluation.context import Context
from rehabplan.io.program_folder import LoadedDesign, load_design
from rehabplan.robot.program import RATE_RANGE_HZ, export_robot
from rehabplan.robot.rate_certificate import (
    BETWEEN_SAMPLES_CHECK,
    DENSE_RATE_HZ,
    between_samples_bound,
    certificate_record,
    certify_design,
    export_force,
    first_certified,
)
from rehabplan.robot.resampling import sample_times


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_design_folder(tmp_path_factory.mktemp("rate") / "design")


@pytest.fixture(scope="module")
def loaded(folder: Path) -> LoadedDesign:
    return load_design(folder)


@pytest.fixture(scope="module")
def certificate(loaded: LoadedDesign):
    return certify_design(loaded.designed, loaded.model, loaded.settings)


def test_the_dense_rate_is_twice_the_fastest_robot_rate() -> None:
    assert DENSE_RATE_HZ >= 2.0 * RATE_RANGE_HZ[1]


def test_the_certificate_checks_every_export_limit_and_the_bound_at_the_dense_rate(
    certificate, loaded: LoadedDesign
) -> None:
    assert certificate.passed
    assert certificate.rate_hz == DENSE_RATE_HZ
    assert certificate.samples == round(loaded.plan.period * DENSE_RATE_HZ) + 1
    names = {c.name for c in certificate.checks}
    assert {"knee_shear_N", "robot_force_N", "continuity.force_step_rate_N_s"} <= names
    assert BETWEEN_SAMPLES_CHECK in names
    record = certificate_record(certificate)
    assert record["passed"] and record["limits_checked"] == len(certificate.checks)
    assert record["min_margin"]["knee_shear_N"] >= 0.0


@pytest.mark.parametrize("rate_hz", [100.0, 137.5, 333.3, 1000.0])
def test_a_certified_design_exports_at_any_robot_rate_over_several_cycles(
    rate_hz: float, loaded: LoadedDesign, folder: Path, tmp_path: Path
) -> None:
    out = tmp_path / "design"
    shutil.copytree(folder, out)
    written = export_robot(dataclasses.replace(loaded, folder=out), rate_hz=rate_hz, cycles=2)
    assert written.passed
    assert written.check("knee_shear_N").min_margin >= 0.0


def test_the_bound_covers_the_phases_between_the_dense_samples(loaded: LoadedDesign) -> None:
    context = Context.build(loaded.model, loaded.settings)
    t = sample_times(loaded.plan.period, DENSE_RATE_HZ, 1)
    _, excess = export_force(loaded.designed, context, t)
    bound = between_samples_bound(excess)
    # every phase within half a step of a dense sample: the quarter and half steps after each
    for offset in (0.25, 0.5):
        _, between = export_force(loaded.designed, context, t[:-1] + offset / DENSE_RATE_HZ)
        assert np.all(between <= np.maximum(bound[:-1], bound[1:]))
    assert np.ptp(excess) > 1.0  # the shear varies: the bound is not trivially met
    assert np.all(bound >= excess)


def test_a_design_no_rate_can_export_is_kept_with_its_failed_limits_recorded(
    loaded: LoadedDesign,
) -> None:
    limits = loaded.settings.limits.model_copy(update={"knee_shear_N": 30.0})
    strict = loaded.settings.model_copy(update={"limits": limits})
    chosen, certificate = first_certified([loaded.designed], loaded.model, strict)
    assert chosen is loaded.designed and not certificate.passed
    record = certificate_record(certificate)
    assert not record["passed"]
    assert any(line.startswith("knee_shear_N") for line in record["failed"])
    assert record["min_margin"]["knee_shear_N"] < 0.0
