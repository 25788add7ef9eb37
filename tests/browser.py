"""The system Chromium for the browser tests (the report's and the clinic app's)."""

from __future__ import annotations

import fcntl
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

_INSTALL_LOCK = Path(tempfile.gettempdir()) / "rehabplan-chromium-install.lock"


def chromium_path() -> str:
    """Path of Debian's ``chromium``, installed with apt-get on a fresh machine; the calling
    test is skipped, saying why, when it cannot be had."""
    path = shutil.which("chromium")
    if path is None:
        # Tests of two clones on one machine would race for apt's locks: the second waits on
        # this lock for the first's installation, then finds chromium on PATH.
        with open(_INSTALL_LOCK, "w") as lock:
            fcntl.lockf(lock, fcntl.LOCK_EX)
            path = shutil.which("chromium") or _apt_install_chromium()
    return path


def _apt_install_chromium() -> str:
    """Install Debian's ``chromium`` with apt-get; skip the calling test, saying why, if that
    fails."""
    try:
        subprocess.run(["apt-get", "update"], check=True, capture_output=True, timeout=600)
        subprocess.run(
            ["apt-get", "install", "-y", "chromium"],
            check=True,
            capture_output=True,
            timeout=1200,
            env={"DEBIAN_FRONTEND": "noninteractive", "PATH": "/usr/sbin:/usr/bin:/sbin:/bin"},
        )
    except (OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"chromium is not installed and apt-get could not install it: {exc}")
    path = shutil.which("chromium")
    if path is None:
        pytest.skip("apt-get installed chromium but no chromium executable is on PATH")
    return path
