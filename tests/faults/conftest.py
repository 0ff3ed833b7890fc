"""The faults tier (``make test-faults``, ``pytest -m faults``): its session-wide fixtures.

The helpers are in ``faultkit.py`` beside this file (put on ``sys.path`` here). The longest
tests' bodies (registered with ``faultkit.lane``) run in one background thread from the
start of the session, beside the others: each command here keeps one of the machine's two
cores busy, so the tier takes about half the time it would one test after the other.
"""

from __future__ import annotations

import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from faultkit import LANES, SMALL, ok, run  # noqa: E402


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


@pytest.fixture(scope="session", autouse=True)
def lanes(request, work):
    """The selected tests' background bodies (``faultkit.LANES``), started now, in order;
    their fixtures are made here, in the main thread."""
    selected = {getattr(item, "originalname", item.name) for item in request.session.items}
    todo = [(name, fn, {f: request.getfixturevalue(f) for f in fixtures})
            for name, (fn, fixtures) in LANES.items() if name in selected]
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="faults-lane")
    took: dict[str, float] = {}

    def timed(name, fn, kw):
        t0 = time.monotonic()
        try:
            fn(**kw)
        finally:
            took[name] = round(time.monotonic() - t0, 1)

    futures = {name: pool.submit(timed, name, fn, kw) for name, fn, kw in todo}
    yield futures
    pool.shutdown(wait=True)
    (work / "lanes.json").write_text(json.dumps(took, indent=1))  # how long each body took
