"""Test fixture: a real, small tmpfs, for tests of what happens when a disk fills.

Mounting needs root (CAP_SYS_ADMIN); without it a test that asks for one is skipped and says why.
Import the fixture into a test module: `from tests.tmpfs_util import tmpfs  # noqa: F401`.
"""

from __future__ import annotations

import shutil
import subprocess
import uuid
from pathlib import Path

import pytest


@pytest.fixture
def tmpfs(tmp_path):
    """mount(size_mb) -> a fresh tmpfs of that size under tmp_path, unmounted when the test ends."""
    mounts: list[Path] = []

    def mount(size_mb: int) -> Path:
        point = tmp_path / f"tmpfs-{uuid.uuid4().hex[:6]}"
        point.mkdir()
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_mb}m", "tmpfs", str(point)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here (needs root/CAP_SYS_ADMIN): {done.stderr.strip() or done.returncode}")
        mounts.append(point)
        return point

    yield mount
    for point in mounts:
        subprocess.run(["umount", "-l", str(point)], check=False)


def fill(directory: Path, leave_free_bytes: int) -> Path:
    """Take all but about `leave_free_bytes` of the file system holding `directory` with a filler file."""
    filler = directory / "filler"
    with open(filler, "wb") as stream:
        remaining = shutil.disk_usage(directory).free - leave_free_bytes
        block = b"\0" * (64 * 1024)
        while remaining > 0:
            stream.write(block[: min(len(block), remaining)])
            remaining -= len(block)
    return filler
