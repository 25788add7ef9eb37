"""One unit-suffix convention (docs/units.md) in names, files and the report's labels: every key
the safety certificate, its envelope and ``comparison.json`` write gets its unit in the report,
with no unit left inside the label, and the promised file columns keep their names."""

from __future__ import annotations

import pytest
from test_safety_export import hand_built_program

from rehabplan.io.files import design_tables
from rehabplan.report.tables import NAMED_UNITS, flatten, split_unit
from rehabplan.robot.certificate import Envelope
from rehabplan.robot.program import COLUMNS, UNITS
from rehabplan.robot.resampling import ForceProfile
from rehabplan.robot.safety import certify
from rehabplan.units import DEG, UNIT_SUFFIXES, unit_suffix

COUNTS = {"passed", "samples", "at_sample", "violating_samples", "non_finite_samples", "factor"}
"""Certificate entries that are counts, flags or ratios: no unit."""
SYMBOLS = {"E_m"}
"""The paper's symbols that look like a suffixed name (E_m is an energy: ``E_m_J``)."""


@pytest.fixture(scope="module")
def program():
    return hand_built_program()


@pytest.fixture(scope="module")
def written_keys(program) -> list[str]:
    """Every dotted key of the certificate, its envelope and comparison.json."""
    certificate = certify(
        program.designed.plan,
        program.model,
        program.settings,
        rate_hz=200.0,
        force_profile=ForceProfile.from_evaluation(program.designed),
    )
    envelope = Envelope.build(program.model, program.settings)
    comparison = program.comparison()
    keys = [k for k, _ in flatten(certificate.to_dict())]
    keys += [f"envelope.{k}" for k, _ in flatten(envelope.to_dict())]
    keys += [f"designed.{k}" for k in comparison["designed"]]
    assert set(comparison["designed"]) == set(comparison["conventional"])
    return keys


@pytest.mark.parametrize(
    ("name", "stem", "unit"),
    [
        ("force_step_rate_N_s", "force_step_rate", "N/s"),
        ("foot_velocity_m_s", "foot_velocity", "m/s"),
        ("hip_flexion_rad_s2", "hip_flexion", "rad/s²"),
        ("reserve_torque_N_m", "reserve_torque", "N·m"),
        ("inertia_x_kg_m2", "inertia_x", "kg·m²"),
        ("specific_tension_N_per_cm2", "specific_tension", "N/cm²"),
        ("time_s", "time", "s"),
        ("rate_hz", "rate", "Hz"),
        ("violating_samples", "violating_samples", ""),
        ("E_f", "E_f", ""),  # N·s: named, not suffixed
        ("_s", "_s", ""),
    ],
)
def test_unit_suffix(name: str, stem: str, unit: str) -> None:
    assert unit_suffix(name) == (stem, unit)


def test_every_written_key_is_labelled_with_its_unit(written_keys: list[str]) -> None:
    assert len(written_keys) > 40
    for key in written_keys:
        label, unit, factor = split_unit(key)
        last = key.split(".")[-1]
        if last in COUNTS or "[" in last:  # a count, or an item of a unit-named list
            continue
        assert unit, f"{key}: no unit"
        # no unit suffix is left in the label (force_step_rate_N_s is N/s, not "…_N" in s)
        for part in label.split("."):
            assert part in set(NAMED_UNITS) | SYMBOLS or unit_suffix(part)[1] == "", (
                f"{key}: {label!r}"
            )
        assert factor == (
            pytest.approx(1.0 / DEG) if unit.startswith("deg") and "rad" in key else 1.0
        )


def test_rates_and_products_in_the_certificate(written_keys: list[str]) -> None:
    shown = {key: split_unit(key)[1:] for key in written_keys}
    assert shown["limits.cycle_boundary.force_step_rate.limit_N_s"] == ("N/s", 1.0)
    assert shown["envelope.program_file.foot_velocity_m_s"] == ("m/s", 1.0)
    assert shown["limits.reserve_torque.min_margin_N_m"] == ("N·m", 1.0)
    assert shown["envelope.continuity.force_rate_N_s"] == ("N/s", 1.0)
    assert shown["designed.E_f"] == ("N·s", 1.0)


def test_file_columns_keep_their_promised_names(program) -> None:
    tables = design_tables(program)
    assert list(tables["knee_loads.csv"]) == [
        "time_s",
        "knee_compression_N",
        "knee_shear_ap_N",
        "knee_shear_ml_N",
        "knee_shear_N",
    ]
    assert list(tables["trajectory.csv"])[:4] == [
        "time_s",
        "hip_flexion_rad",
        "hip_flexion_rad_s",
        "hip_flexion_rad_s2",
    ]
    assert COLUMNS == (
        "time_s",
        "x_m",
        "y_m",
        "z_m",
        "vx_m_s",
        "vy_m_s",
        "vz_m_s",
        "fx_N",
        "fy_N",
        "fz_N",
    )
    assert UNITS["vx_m_s"] == "m/s" and UNITS["fx_N"] == "N"
    for columns in tables.values():  # every design column names its unit
        for name in columns:
            assert unit_suffix(name)[1] in UNIT_SUFFIXES.values(), name
