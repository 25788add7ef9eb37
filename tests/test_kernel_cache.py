"""The compiled kernels' disk cache is named by the package's sources (no stale kernels)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numba.core import config as numba_config

from rehabplan import kernel_cache
from rehabplan.kernel_cache import cache_root, sources_digest


def _tree(root: Path, constants: str) -> Path:
    (root / "sub").mkdir(parents=True, exist_ok=True)
    (root / "kernel.py").write_text("from sub.constants import N\n")
    (root / "sub" / "constants.py").write_text(constants)
    (root / "notes.txt").write_text("not a source")
    return root


def test_digest_follows_every_source_file_and_nothing_else(tmp_path: Path) -> None:
    tree = _tree(tmp_path / "a", "N = 7\n")
    before = sources_digest(tree)
    assert sources_digest(tree) == before  # deterministic
    (tree / "notes.txt").write_text("edited")
    assert sources_digest(tree) == before  # only Python sources count
    # a constant another module's kernel would freeze: the kernel's own file is unchanged
    (tree / "sub" / "constants.py").write_text("N = 8\n")
    assert sources_digest(tree) != before
    (tree / "sub" / "constants.py").write_text("N = 7\n")
    assert sources_digest(tree) == before
    # a file moved (same contents, another module)
    (tree / "sub" / "constants.py").rename(tree / "constants.py")
    assert sources_digest(tree) != before


def test_cache_root_honours_numba_cache_dir(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert cache_root() == tmp_path / "mine"
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_root() == tmp_path / "xdg" / "rehabplan" / "numba"


def test_kernels_cache_in_this_version_s_directory() -> None:
    """Importing the package points Numba at ``root/digest``, and a kernel's cache index is
    written (or found) there."""
    from rehabplan.model.dynamics import _cross

    directory = Path(numba_config.CACHE_DIR)
    assert directory.name == sources_digest(kernel_cache.PACKAGE)
    assert directory.parent == cache_root()
    a, b, out = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.empty(3)
    _cross(a, b, out)
    assert np.allclose(out, [0.0, 0.0, 1.0])
    assert list(directory.rglob("dynamics._cross-*.nbi"))
