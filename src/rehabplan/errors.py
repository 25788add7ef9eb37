"""One exception family for everything rehabplan raises on purpose."""

from __future__ import annotations


class RehabPlanError(Exception):
    """Base class of every error rehabplan raises deliberately."""


class ConfigError(RehabPlanError, ValueError):
    """Bad input: a field is missing, of the wrong type, non-finite or out of range.

    The message names the field and the allowed range.
    """


class ModelError(RehabPlanError):
    """The model data are inconsistent, or a computation on the model failed numerically."""


class InfeasibleError(RehabPlanError):
    """No admissible plan, force or muscle solution satisfies the constraints."""


class SafetyError(RehabPlanError):
    """A program violates a safety limit and must not be exported or executed."""


def check_range(
    field: str,
    value: object,
    low: float,
    high: float,
    *,
    integer: bool = False,
    low_open: bool = False,
) -> float:
    """``value`` as a number, if it is one within ``[low, high]`` (the settings' message form).

    The one hand-written range check, for the inputs that are not settings records (command
    line values, program-file records, the certificate's continuity limits): its message names
    the field and the range, as :func:`~rehabplan.settings.settings_from_dict` does.

    Parameters
    ----------
    field : str
        The field's name as the user writes it (``--rate-hz``, ``continuity.factor``).
    value : object
        A number, or its text (a command-line value).
    low, high : float
        The accepted range, closed unless ``low_open`` (``high`` may be ``inf``: no bound).
    integer : bool
        Accept whole numbers only (``int``, not ``bool``, or an integer's text).
    low_open : bool
        Exclude ``low`` itself.

    Raises
    ------
    ConfigError
        ``"<field>: expected a number in [low, high], got <value>"``.
    """
    number: float | None = None
    if isinstance(value, str):
        try:
            number = int(value) if integer else float(value)
        except ValueError:
            number = None
    elif isinstance(value, int | float) and not isinstance(value, bool):
        number = value if not integer or isinstance(value, int) else None
    above = number is not None and (number > low if low_open else number >= low)
    if number is None or not (above and number <= high and number == number):
        kind = "an integer" if integer else "a number"
        bounds = (
            f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high == float('inf') else ']'}"
        )
        raise ConfigError(f"{field}: expected {kind} in {bounds}, got {value!r}")
    return number
