"""Real file-system faults for the tests: a tiny tmpfs that fills up, a read-only bind mount.

Mounting needs root. As root (CI runs the suite as root) a mount that fails is a test failure,
not a skip: the real fault is what the test is for. Without root the fixture skips and the
mocked variants beside the tests stand in. Every mount is undone in a ``finally``
(:func:`mounted`), also when the test fails.
"""
from __future__ import annotations

import os
import subprocess
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import pytest

#: True when the suite may mount (the real-fault tests run; the mocks are for the rest)
CAN_MOUNT = hasattr(os, "geteuid") and os.geteuid() == 0


def _mount(*args: str) -> None:
    r = subprocess.run(["mount", *args], capture_output=True, text=True, timeout=30)
    if r.returncode != 0:
        pytest.fail(f"mount {' '.join(args)} failed as root: {r.stderr.strip()}")


def umount(path: Path) -> None:
    """Unmount ``path`` (lazily: a process of a failed test may still hold a file open)."""
    subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=30)


@contextmanager
def mounted(path: Path, size: str) -> Iterator[Path]:
    """A tmpfs of ``size`` (``"16k"``, ``"2m"``) mounted on the folder ``path`` (created)."""
    path.mkdir(parents=True, exist_ok=True)
    _mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path))
    try:
        yield path
    finally:
        umount(path)


@contextmanager
def read_only_view(src: Path, view: Path) -> Iterator[Path]:
    """``src`` bind-mounted read-only on ``view`` (created): every write through ``view`` fails
    with EROFS, as on a read-only share; ``src`` stays writable."""
    view.mkdir(parents=True, exist_ok=True)
    _mount("--bind", str(src), str(view))
    try:
        _mount("-o", "remount,ro,bind", str(view))
        yield view
    finally:
        umount(view)


@pytest.fixture()
def root_mounts():
    """Skip without root (the mocked variant of the test runs instead)."""
    if not CAN_MOUNT:
        pytest.skip("mounting a tmpfs or a read-only bind needs root (the mocked variant runs)")
