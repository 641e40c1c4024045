"""Shared fixtures.

The team folder `../shared` (beside the repository; or wherever RAG3DSG_TEAM_SHARED points)
holds real data and models for tests. The product never imports from it; tests that need it
skip with a reason where it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def team_shared_dir() -> Path:
    return Path(os.environ.get("RAG3DSG_TEAM_SHARED", REPO_ROOT.parent / "shared"))


@pytest.fixture
def team_shared() -> Path:
    """The team folder with data/ and models/, or skip."""
    path = team_shared_dir()
    if not (path / "data").is_dir():
        pytest.skip(f"team data folder not found at {path} (set RAG3DSG_TEAM_SHARED to its location)")
    return path


def pytest_report_header(config) -> list[str]:
    """Say up front when the temporary folder's disk is nearly full.

    The recorder pauses images below RecorderConfig.min_free_disk_bytes (by design: a robot's
    IMU and poses outlive its camera on a full disk), so on such a machine the recording and
    streaming tests fail on missing images, far from the cause.
    """
    import shutil
    import tempfile

    from shared.capture.recorder_types import RecorderConfig

    folder = tempfile.gettempdir()
    free = shutil.disk_usage(folder).free
    floor = RecorderConfig().min_free_disk_bytes
    line = f"free disk at {folder}: {free / 1024**3:.1f} GiB"
    if free < 2 * floor:
        line += (f" -- LOW: below {2 * floor / 1024**3:.0f} GiB the recorder may pause images mid-test "
                 "(min_free_disk_bytes) and recording tests fail; free some space first")
    return [line]
