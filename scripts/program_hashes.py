"""SHA-256 of ``program.json`` for three patients designed from fixed seeds.

A refactoring that must not change any result is checked by running this script before and
after it: the three hashes must be equal.  Each patient is designed through the command line
(``python -m rehabplan.cli design``, so the check does not depend on module paths) with a quick GA
search and no figures, in a temporary folder.

Usage::

    PYTHONPATH=src python scripts/program_hashes.py [--seed 3]
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import tempfile
from pathlib import Path

PATIENTS = (
    ("1.75", "70", "male", "right"),
    ("1.62", "58", "female", "left"),
    ("1.90", "95", "male", "left"),
)
"""(height m, mass kg, sex, side) of the three patients checked."""

QUICK_SETTINGS = (
    "[ga]\npopulation_size = 16\nmax_generations = 5\n"
    "[exercise]\nsamples_per_cycle = 48\nsearch_samples_per_cycle = 32\n"
    "[search]\nperiod_s = [6.0, 10.0]\nforce_N = [0.0, 20.0]\n"
)
"""A quick search (that of ``tests/test_design.py``) designed on a finer program grid."""


def program_hash(patient: tuple[str, str, str, str], seed: int, work: Path) -> str:
    """Design one patient with ``seed`` and return the SHA-256 of its ``program.json``."""
    height, mass, sex, side = patient
    out = work / f"{height}-{mass}-{sex}-{side}"
    settings = work / "quick.toml"
    settings.write_text(QUICK_SETTINGS, encoding="utf-8")
    command = [
        sys.executable, "-m", "rehabplan.cli", "design",
        "--height-m", height, "--mass-kg", mass, "--sex", sex, "--side", side,
        "--settings", str(settings), "--seed", str(seed), "--no-figures", "--out", str(out),
    ]  # fmt: skip
    subprocess.run(command, check=True, capture_output=True)
    return hashlib.sha256((out / "program.json").read_bytes()).hexdigest()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=3, help="seed of every design (default 3)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        for patient in PATIENTS:
            print(" ".join(patient), program_hash(patient, args.seed, Path(folder)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
