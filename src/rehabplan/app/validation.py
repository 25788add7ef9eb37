"""Checking what forms and the API submit, with the package's own validation.

A patient goes through :class:`rehabplan.config.Patient` and a design's settings through
:func:`rehabplan.settings.settings_from_dict`, so the app accepts exactly what the command line
accepts, with the same ranges and messages.  Errors come back by field name, for a form's
per-field messages and for a 422 body naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rehabplan import presets
from rehabplan.config import HEIGHT_RANGE_M, MASS_RANGE_KG, Patient, check_number
from rehabplan.designer import Optimizer
from rehabplan.errors import ConfigError
from rehabplan.settings import settings_from_dict

PATIENT_FIELDS = ("code", "height_m", "mass_kg", "sex", "side")
"""Fields of a patient record; ``sex`` and ``side`` default to ``male`` and ``right``."""
CODE_MAX = 64
"""Longest patient code (characters)."""
SEED_MAX = 2**32 - 1
"""Largest seed (the cohort's seeds are 32-bit)."""


def _field_of(message: str, default: str) -> str:
    head = message.split(":", 1)[0].strip()
    return head if head and " " not in head else default


def check_patient(values: dict[str, Any]) -> tuple[dict[str, Any], dict[str, str]]:
    """A patient's stored fields, or the errors by field.

    Parameters
    ----------
    values : dict
        ``code``, ``height_m``, ``mass_kg`` and optionally ``sex``, ``side`` (numbers may be
        given as text, as forms send them).

    Returns
    -------
    (dict, dict)
        The clean fields (empty if any error) and ``{field: message}``.
    """
    errors: dict[str, str] = {}
    unknown = sorted(set(values) - set(PATIENT_FIELDS))
    for name in unknown:
        errors[name] = f"{name}: unknown field; expected {list(PATIENT_FIELDS)}"
    code = values.get("code")
    code = code.strip() if isinstance(code, str) else code
    if not isinstance(code, str) or not code:
        errors["code"] = "code: required, the clinic's patient code"
    elif len(code) > CODE_MAX or not all(c.isalnum() or c in "._-" for c in code):
        errors["code"] = f"code: expected 1 to {CODE_MAX} letters, digits, '.', '_' or '-'"
    fields: dict[str, Any] = {}
    for name, (low, high), unit in (
        ("height_m", HEIGHT_RANGE_M, "m"),
        ("mass_kg", MASS_RANGE_KG, "kg"),
    ):
        value = values.get(name)
        if value is None or value == "":
            errors[name] = f"{name}: required"
            continue
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                errors[name] = f"{name}: expected a number, got {value!r}"
                continue
        try:  # each field's own range first, so that a form shows every bad field at once
            fields[name] = check_number(name, value, low, high, unit)
        except ConfigError as exc:
            errors[name] = str(exc)
    fields["sex"] = values.get("sex") or "male"
    fields["side"] = values.get("side") or "right"
    if not errors.keys() & {"height_m", "mass_kg"}:
        try:
            patient = Patient(**fields)
        except ConfigError as exc:
            errors[_field_of(str(exc), "height_m")] = str(exc)
        else:
            fields = patient.to_dict()
    if errors:
        return {}, errors
    return {"code": code, **fields}, errors


@dataclass(frozen=True)
class DesignRequest:
    """A validated design request: seed, optimizer and the settings as submitted."""

    seed: int
    optimizer: str
    settings: dict[str, Any]


def check_design(
    seed: Any, optimizer: Any, settings: Any, preset: Any = None
) -> tuple[DesignRequest | None, dict[str, str]]:
    """A design request, or the errors by field (``seed``, ``optimizer``, ``preset``,
    ``settings.<path>``).  A ``preset`` (:func:`rehabplan.presets.available`) is the base the
    settings override key by key, as ``rehabplan design --preset NAME --settings FILE`` does;
    the request then holds the merged settings."""
    errors: dict[str, str] = {}
    if preset not in (None, ""):
        if preset in presets.available():
            if isinstance(settings, dict):
                settings = presets.merge(presets.preset_values(preset), settings)
        else:
            errors["preset"] = (
                f"preset: unknown preset {preset!r}; expected one of {list(presets.available())}"
            )
    if isinstance(seed, str):
        seed = int(seed) if seed.strip().isdigit() else seed
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        errors["seed"] = f"seed: expected an integer in [0, {SEED_MAX}], got {seed!r}"
    try:
        optimizer = Optimizer(optimizer).value
    except ValueError:
        errors["optimizer"] = (
            f"optimizer: expected one of {[o.value for o in Optimizer]}, got {optimizer!r}"
        )
    if not isinstance(settings, dict):
        errors["settings"] = "settings: expected an object of settings sections"
    else:
        try:
            settings_from_dict(settings)
        except ConfigError as exc:
            message = str(exc)
            path = message.removeprefix("settings: ").split(":", 1)[0]
            errors[f"settings.{path}" if path and " " not in path else "settings"] = message
    if errors:
        return None, errors
    return DesignRequest(seed, optimizer, settings), errors
