"""No Python or numpy warning reaches the terminal of ``run`` and ``cohort`` on valid input:
both commands are run as a user would, with every warning turned into an error (``-W error``
for the command, ``PYTHONWARNINGS=error`` for its worker processes)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kinect_eval.simulate import simulate_cohort

#: what Python prints for a warning (``...: RuntimeWarning: invalid value ...``) or for an
#: exception raised by one under ``-W error``
WARNING_LINE = re.compile(r"\b\w*Warning\b")


@pytest.fixture(scope="module")
def cohort(tmp_path_factory) -> Path:
    """One subject, one short squat episode of a few seconds, its clock offsets estimated
    (the estimator's edge cases on short episodes are where warnings came from)."""
    root = tmp_path_factory.mktemp("nowarn") / "cohort"
    simulate_cohort(root, 1, seed=4, tasks=["squat"], profile="short_episodes")
    return root


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONWARNINGS": "error"}
    return subprocess.run([sys.executable, "-W", "error", "-m", "kinect_eval.cli.main", *args],
                          capture_output=True, text=True, env=env, timeout=1800)


def _no_warning(proc: subprocess.CompletedProcess[str]) -> None:
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [ln for ln in proc.stderr.splitlines() if WARNING_LINE.search(ln)]
    assert not lines, "\n".join(lines[:20])
    assert "Traceback" not in proc.stderr


def test_run_prints_no_python_warning(cohort, tmp_path) -> None:
    _no_warning(_cli("run", str(cohort / "S01"), "--out", str(tmp_path / "run"),
                     "--variants", "H", "--jobs", "2"))
    assert (tmp_path / "run" / "table2_joint_errors.csv").is_file()


def test_cohort_prints_no_python_warning(cohort, tmp_path) -> None:
    _no_warning(_cli("cohort", str(cohort), "--out", str(tmp_path / "cohort"),
                     "--variants", "H"))
    assert (tmp_path / "cohort" / "cohort.json").is_file()


def test_refine_of_a_curve_without_a_finite_peak_warns_nothing() -> None:
    """A bootstrap replicate whose curve is -inf at every lag (no overlap long enough) used to
    give ``inf - inf`` in the parabola's denominator."""
    import warnings

    from kinect_eval.alignment.timealign import _refine

    c = np.array([[-np.inf] * 5, [0.1, 0.5, 0.9, 0.5, 0.1], [-np.inf, 0.2, 0.4, -np.inf, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        frac = _refine(c, np.array([0, 2, 2]))
    assert frac.tolist() == [0.0, 0.0, 0.0]
