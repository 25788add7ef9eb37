"""Where the compiled kernels' disk cache lives: one directory per version of the sources.

Numba keys a cached kernel on the contents of its own source file only.  A kernel that inlines
another module's kernel (the online knee model calls :func:`rehabplan.muscles.kernel.solve_frame`)
or freezes another module's constant (``N_DOF``, the solver's tolerances) would load stale
machine code after that other module changed, in a git checkout after a pull or in an
environment after an upgrade (pip leaves Numba's cache files behind).  So the cache directory
is named by a digest of every source file of the package: any change to the sources compiles
every kernel afresh once, and no kernel ever runs code older than its sources.

The root is ``$NUMBA_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/rehabplan/numba`` (default
``~/.cache/rehabplan/numba``); about 7 MB a version, safe to delete at any time.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from numba.core import config as numba_config

PACKAGE = Path(__file__).resolve().parent
"""The package's source directory."""


def sources_digest(package: Path = PACKAGE) -> str:
    """Hex digest (16 characters) of the Python sources under ``package``: their paths
    (relative to it) and contents."""
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()[:16]


def cache_root() -> Path:
    """The directory under which each version's cache lives (see the module docstring)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rehabplan" / "numba"


def use_versioned_cache() -> Path:
    """Point Numba's disk cache at this version's directory (before any kernel is compiled).

    Returns
    -------
    Path
        The directory. Where it cannot be created, Numba falls back to its own locations.
    """
    directory = cache_root() / sources_digest()
    # set by Numba's environment reader, invisible to type checkers
    setattr(numba_config, "CACHE_DIR", str(directory))  # noqa: B010
    return directory
