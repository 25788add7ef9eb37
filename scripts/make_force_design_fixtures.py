"""Write the plans that ``tests/test_force_design.py`` examines, chosen by their stated property.

Regenerate with ``make fixtures`` or directly::

    .venv/bin/python scripts/make_force_design_fixtures.py [--out tests/fixtures]

Regenerate whenever the force design, the static optimisation, the trajectory or the search
changes the plans below: the tests assert each plan's property and fail, naming this script,
when a plan no longer has it.  Nothing here is picked by hand; every plan is the first one, in a
fixed order, that has its property:

- ``paper``: the program :func:`rehabplan.designer.design` returns for the standard adult
  (1.75 m, 70 kg) with the paper's settings, its GA and seed 1, and the frames of its
  force design the exact fallback corrected (``exact_frames``: the first, the middle and the last
  of them) and the three frames whose force it changed most (``excess_frames``);
- ``lateral``: with 64 samples per cycle, the first random plan (``numpy`` generator seeded
  ``LATERAL_SEED``, a mostly medio-lateral initial force) on which eq. 7 converges on at least 20
  frames, at least one of them in 5 steps or more;
- ``zero_margin``: with ``robot.shear_margin_N = 0`` (and ``online_margin_N = 0``) and 32 samples, the first random plan
  (generator seeded ``ZERO_MARGIN_SEED``) that is feasible with at least 3 frames converged by
  eq. 7 (they approach the limit from above).

The file records the package version and each plan's exact SI values (``Plan.to_dict``).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import rehabplan as rp
from rehabplan.designer import design
from rehabplan.evaluation.plans import evaluate
from rehabplan.evaluation.records import Evaluation
from rehabplan.exercise.plan import Plan, plan_space
from rehabplan.robot.force_design import Method
from rehabplan.robot.force_direction import force_direction
from rehabplan.settings import Settings, settings_from_dict

ROOT = Path(__file__).resolve().parents[1]
FILE = "force_design_plans.json"
QUICK = {"exercise": {"samples_per_cycle": 32, "search_samples_per_cycle": 16}}
LATERAL_SETTINGS = {"exercise": {"samples_per_cycle": 64}}
ZERO_MARGIN_SETTINGS = QUICK | {"robot": {"shear_margin_N": 0.0, "online_margin_N": 0.0}}
LATERAL_SEED, ZERO_MARGIN_SEED = 7, 8
MAX_DRAWS = 400


def _first(
    model: rp.LegModel,
    settings: Settings,
    seed: int,
    draw: Callable[[np.random.Generator], np.ndarray],
    wanted: Callable[[Evaluation], bool],
) -> Plan:
    """The first plan drawn (unit-cube coordinates from ``draw``) whose evaluation is ``wanted``."""
    space = plan_space(model, settings)
    rng = np.random.default_rng(seed)
    for _ in range(MAX_DRAWS):
        plan = space.plans((space.lower + draw(rng) * (space.upper - space.lower))[None, :])[0]
        try:
            ev = evaluate(plan, model, settings)
        except rp.RehabPlanError:
            continue
        if wanted(ev):
            return plan
    raise SystemExit(f"no plan with the property in {MAX_DRAWS} draws (seed {seed})")


def _gentle(rng: np.random.Generator, lateral: bool) -> np.ndarray:
    """Unit-cube plan coordinates: gentle accelerations, long periods, force direction chosen."""
    u = rng.uniform(0.0, 1.0, 12)
    u[[2, 3, 6, 7]] *= 0.4
    u[8] = 0.5 + 0.5 * u[8]
    if lateral:  # rz near 0 or 180°, ry near ±90°: the force points mostly along z
        u[11] = rng.choice([0.02, 0.98]) + rng.uniform(-0.02, 0.02)
    return u


def paper_fixture() -> dict[str, Any]:
    """The paper-settings program's plan and the frames its tests examine."""
    program = design(rp.Patient(1.75, 70.0), Settings(), optimizer="ga", seed=1)
    plan, d = program.designed.plan, program.designed.design
    exact = np.flatnonzero(d.method == Method.EXACT)
    if exact.size < 3:
        raise SystemExit("the paper example has fewer than 3 frames corrected by the fallback")
    change = np.linalg.norm(
        d.f_ext - plan.force_N * force_direction(plan.force_rz, plan.force_ry), axis=1
    )
    return {
        "plan": plan.to_dict(),
        "exact_frames": [int(exact[0]), int(exact[exact.size // 2]), int(exact[-1])],
        "excess_frames": sorted(int(i) for i in np.argsort(-change)[:3]),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "tests" / "fixtures")
    args = parser.parse_args()
    model = rp.build_model(rp.Patient(1.75, 70.0))

    def converges_by_eq7(ev: Evaluation) -> bool:
        rows = ev.design.method == Method.EQ7
        return rows.sum() >= 20 and ev.design.iterations[rows].max(initial=0) >= 5

    def zero_margin(ev: Evaluation) -> bool:
        return ev.feasible and np.count_nonzero(ev.design.method == Method.EQ7) >= 3

    record = {
        "version": rp.__version__,
        "script": "scripts/make_force_design_fixtures.py",
        "paper": paper_fixture(),
        "lateral": _first(
            model,
            settings_from_dict(LATERAL_SETTINGS),
            LATERAL_SEED,
            lambda rng: _gentle(rng, lateral=True),
            converges_by_eq7,
        ).to_dict(),
        "zero_margin": _first(
            model,
            settings_from_dict(ZERO_MARGIN_SETTINGS),
            ZERO_MARGIN_SEED,
            lambda rng: _gentle(rng, lateral=False),
            zero_margin,
        ).to_dict(),
    }
    path = args.out / FILE
    path.write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
