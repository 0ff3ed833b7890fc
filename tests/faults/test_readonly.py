"""Read-only inputs: a session folder and its protocol on a read-only mount run normally and
are never written to (hashes and modification times compared before and after).

The tests run as root here, and root writes through ``chmod a-w``; dropping to ``nobody``
is not possible either (the interpreter lives under ``/root``, mode 0700). So the inputs are
bind-mounted read-only on themselves in a private mount namespace (``unshare --mount``;
skipped where that cannot be done). A probe write there must fail with EROFS."""

from __future__ import annotations

import shutil

import pytest
from faultkit import (
    SHORT,
    beside,
    namespaces_reason,
    ok,
    run,
    run_in_namespace,
    stamps,
)

pytestmark = pytest.mark.faults


def test_run_on_a_read_only_session_and_protocol(work):
    why = namespaces_reason()
    if why:
        pytest.skip(why)
    from kinect_eval.io.resources import data_dir

    base = work / "read-only"
    inputs = base / "inputs"
    (inputs / "protocols").mkdir(parents=True)
    protocol = inputs / "protocols" / "colombel2020.toml"
    shutil.copy(data_dir() / "colombel2020.toml", protocol)
    session = inputs / "session"
    ok(run(["simulate", str(session), *SHORT, "--protocol", str(protocol), "--seed", "6",
            "--true-offsets"], base / "logs"))
    assert str(protocol) in (session / "session.toml").read_text()
    before = stamps(inputs)
    out = base / "out"
    p, ns = run_in_namespace(["run", str(session), "--out", str(out), "--quiet",
                              "--variants", "H", "--jobs", "1"], base / "logs", ro=[inputs])
    assert ns["ro_write"] == {str(inputs): "EROFS"}  # the mount was read-only
    assert ns["rc"] == 0, p.stderr
    assert (out / "run.json").is_file() and (out / "table2_joint_errors.csv").is_file()
    assert beside(out) == []
    assert stamps(inputs) == before
