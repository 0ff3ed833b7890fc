"""The faults tier (``make test-faults``, ``pytest -m faults``): its session-wide fixtures.

The helpers are in ``faultkit.py`` beside this file (put on ``sys.path`` here).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from faultkit import SMALL, ok, run  # noqa: E402


@pytest.fixture(scope="session")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("faults")


@pytest.fixture(scope="session")
def session_dir(work) -> Path:
    """One simulated session: a 4 s squat, 6 cameras (``kinect-eval simulate``)."""
    root = work / "session"
    ok(run(["simulate", str(root), *SMALL, "--seed", "0", "--true-offsets"], work / "logs"))
    return root


@pytest.fixture(scope="session")
def cohort_dir(work) -> Path:
    """A 3-subject simulated cohort of such sessions (``kinect-eval simulate --subjects 3``)."""
    root = work / "cohort"
    ok(run(["simulate", str(root), *SMALL, "--seed", "0", "--subjects", "3", "--true-offsets"],
           work / "logs"))
    return root
