"""No room: a file-size limit (``ulimit -f``: EFBIG) or a full disk (a small tmpfs: ENOSPC).
A one-line error naming the output, a non-zero exit code, no partial output, inputs
untouched."""

from __future__ import annotations

import pytest
from faultkit import (
    SMALL,
    beside,
    limited,
    namespaces_reason,
    one_line,
    run,
    run_in_namespace,
    stamps,
)

pytestmark = pytest.mark.faults

LIMIT_B = 64 * 1024  # the fused skeletons' CSV (~100 KB) and the mocap C3D (~140 KB) exceed it


def test_run_under_a_file_size_limit(session_dir, work):
    base = work / "efbig-run"
    out = base / "out"
    before = stamps(session_dir)
    p = run(["run", str(session_dir), "--out", str(out), "--quiet", "--variants", "H",
             "--jobs", "1"], base / "logs", prefix=limited(LIMIT_B, True))
    assert p.popen.returncode == 1, p.stderr
    line = one_line(p.stderr)
    assert line.startswith(f"error: {out}: cannot write the output: File too large"), line
    assert "nothing was written" in line
    assert not out.exists() and beside(out) == []
    assert stamps(session_dir) == before


@pytest.mark.parametrize("ignore_sigxfsz", [True, False], ids=["SIGXFSZ-ignored", "default"])
def test_simulate_under_a_file_size_limit(work, ignore_sigxfsz):
    """The mocap C3D is written by ezc3d, which does not check its writes: the file stops at
    the limit without an error; atomic_path sees it reach the limit and refuses it. Without
    the test ignoring SIGXFSZ, the CLI ignores it itself (else the signal kills it)."""
    base = work / f"efbig-simulate-{ignore_sigxfsz}"
    out = base / "out"
    p = run(["simulate", str(out), *SMALL, "--seed", "4"], base / "logs",
            prefix=limited(LIMIT_B, ignore_sigxfsz))
    assert p.popen.returncode == 1, p.stderr
    line = one_line(p.stderr)
    assert line.startswith(f"error: {out}: cannot write the output: File too large"), line
    assert "(writing mocap/" in line, line
    assert not out.exists() and beside(out) == []


def _no_namespaces() -> None:
    why = namespaces_reason()
    if why:
        pytest.skip(why)


def test_run_on_a_full_disk(session_dir, work):
    _no_namespaces()
    base = work / "enospc-run"
    disk = base / "disk"
    out = disk / "out"
    before = stamps(session_dir)
    p, ns = run_in_namespace(["run", str(session_dir), "--out", str(out), "--quiet",
                              "--variants", "H", "--jobs", "1"], base / "logs",
                             tmpfs=[(disk, "256k")])
    assert ns["rc"] == 1, p.stderr
    line = one_line(p.stderr)
    assert line.startswith(f"error: {out}: cannot write the output: No space left on device")
    assert ns["listing"][str(disk)] == []  # nothing at all: no output, no staging folder
    assert stamps(session_dir) == before


def test_cohort_on_a_full_disk(cohort_dir, work):
    """The first session fills the disk: the cohort stops there (the other sessions would
    fail the same way), removes its staging folder and names its output."""
    _no_namespaces()
    base = work / "enospc-cohort"
    disk = base / "disk"
    out = disk / "out"
    before = stamps(cohort_dir)
    p, ns = run_in_namespace(["cohort", str(cohort_dir), "--out", str(out), "--quiet",
                              "--variants", "H"], base / "logs", tmpfs=[(disk, "256k")])
    assert ns["rc"] == 1, p.stderr
    line = one_line(p.stderr)
    assert line.startswith(f"error: {out}: cannot write the output: No space left on device")
    assert ns["listing"][str(disk)] == []
    assert stamps(cohort_dir) == before
