"""Files of the probabilistic certificate, written all-or-nothing into a design folder:
``certificate_uncertainty.json``, the peak-shear histogram and the sensitivity bar chart; and
read back for the report."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rehabplan.errors import ModelError
from rehabplan.io.files import atomic_directory, write_json
from rehabplan.uncertainty.certificate import SHEAR, UncertaintyCertificate

JSON_FILE = "certificate_uncertainty.json"
HISTOGRAM_FILE = "uncertainty_shear.png"
SENSITIVITY_FILE = "uncertainty_sensitivity.png"


def _histogram(path: Path, cert: UncertaintyCertificate) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    entry = cert.record["limits"][SHEAR]
    shear = cert.peak_shear_N[np.isfinite(cert.peak_shear_N)]
    fig, ax = plt.subplots(figsize=(6.0, 3.6), layout="constrained")
    ax.hist(shear, bins=min(40, max(10, shear.size // 5)), color="0.55")
    ax.axvline(entry["limit"], color="tab:red", label=f"limit {entry['limit']:g} N")
    lo, hi = entry["p_exceed_ci95"]
    ax.set_title(
        f"{cert.record['samples']} sampled patients: P(exceed) = {entry['p_exceed']:.3f} "
        f"[{lo:.3f}, {hi:.3f}]; {cert.record['unbalanced_samples']} unbalanced (not shown)",
        fontsize=9,
    )
    ax.set_xlabel("peak knee shear over the cycle (N)")
    ax.set_ylabel("samples")
    ax.legend()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _sensitivity(path: Path, cert: UncertaintyCertificate) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mu = cert.record["sensitivity"][SHEAR]
    names = sorted(mu, key=mu.get)
    fig, ax = plt.subplots(figsize=(6.0, 3.0), layout="constrained")
    ax.barh(names, [mu[n] for n in names], color="tab:blue")
    ax.set_xlabel("Morris μ* of the peak knee shear (N)")
    ax.set_title("sensitivity to each parameter group", fontsize=9)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_uncertainty(cert: UncertaintyCertificate, folder: str | Path) -> list[Path]:
    """Write the certificate's JSON and its two figures into ``folder``; nothing on failure."""
    out = Path(folder)
    with atomic_directory(out) as tmp:
        write_json(tmp / JSON_FILE, cert.record)
        _histogram(tmp / HISTOGRAM_FILE, cert)
        _sensitivity(tmp / SENSITIVITY_FILE, cert)
    return [out / JSON_FILE, out / HISTOGRAM_FILE, out / SENSITIVITY_FILE]


@dataclass(frozen=True)
class StoredUncertainty:
    """A design folder's probabilistic certificate as written by :func:`write_uncertainty`.

    Attributes
    ----------
    record : dict
        ``certificate_uncertainty.json``.
    images : dict[str, bytes]
        PNG bytes of the histogram and the sensitivity chart, by file name (those present).
    """

    record: dict[str, Any]
    images: dict[str, bytes]


def read_uncertainty(folder: str | Path) -> StoredUncertainty | None:
    """The certificate in ``folder`` (``None`` if :data:`JSON_FILE` is not there).

    Raises
    ------
    ModelError
        If the JSON file is not a JSON object with the certificate's keys.
    """
    path = Path(folder) / JSON_FILE
    if not path.exists():
        return None
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ModelError(f"{path}: not valid JSON ({exc})") from None
    missing = {"samples", "seed", "limits", "unbalanced_samples", "sensitivity"} - set(
        record if isinstance(record, dict) else ()
    )
    if missing:
        raise ModelError(f"{path}: not a probabilistic certificate (missing {sorted(missing)})")
    images = {
        name: (Path(folder) / name).read_bytes()
        for name in (HISTOGRAM_FILE, SENSITIVITY_FILE)
        if (Path(folder) / name).exists()
    }
    return StoredUncertainty(record, images)
