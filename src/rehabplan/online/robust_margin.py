"""The corrector's run-time shear margin, and the robust design's headroom it may keep.

A robust design (``[robust]``, :mod:`rehabplan.uncertainty.robust`) holds the program's nominal
knee shear ``search.robust.nominal_shear_margin_N`` below the limit, so that sampled patients
keep the limit too.  The corrector's nominal run-time knee model would spend that headroom on
corrections; with ``[online] keep_robust_margin`` its shear target stays at the robust
program's nominal level instead (docs/method.md §21: a heuristic, since the scenarios validated
the designed states and force, not the corrected ones).
"""

from __future__ import annotations

from typing import Any

from rehabplan.online.settings import OnlineSettings


def robust_record(program: Any) -> dict[str, Any] | None:
    """``search.robust`` of a designed program (a :class:`~rehabplan.program.Program`'s
    evidence, or a loaded design's ``program.json``), ``None`` for a nominal design."""
    evidence = getattr(program, "evidence", None)
    if isinstance(evidence, dict) and isinstance(evidence.get("robust"), dict):
        return evidence["robust"]
    record = getattr(program, "record", None)
    search = record.get("search") if isinstance(record, dict) else None
    robust = search.get("robust") if isinstance(search, dict) else None
    return robust if isinstance(robust, dict) else None


def run_time_shear_margin_N(program: Any, online: OnlineSettings) -> float:
    """Room below the knee-shear limit that the corrector's target keeps (N).

    ``online.shear_margin_N``; with ``online.keep_robust_margin`` and a robust design, the
    larger of it and the design's ``nominal_shear_margin_N``."""
    robust = robust_record(program) if online.keep_robust_margin else None
    if robust is None:
        return online.shear_margin_N
    return max(online.shear_margin_N, float(robust["nominal_shear_margin_N"]))
