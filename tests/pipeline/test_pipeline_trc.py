"""A session whose mocap is TRC (as OpenSim / Pose2Sim write it) runs end to end and gives the
tables the same session gives with its C3D files."""

from __future__ import annotations

import shutil

import pandas as pd

from kinect_eval.cli.main import main
from kinect_eval.io.c3d import load_c3d
from kinect_eval.io.trc import write_trc
from kinect_eval.simulate import simulate_session


def test_session_with_trc_mocap_runs_end_to_end(tmp_path, capsys):
    c3d_session = tmp_path / "c3d_session"
    simulate_session(c3d_session, protocol="colombel2020", seed=11, tasks=["squat"],
                     repetitions=1, duration_s=3.0)
    trc_session = tmp_path / "trc_session"
    shutil.copytree(c3d_session, trc_session)
    manifest = trc_session / "session.toml"
    text = manifest.read_text()
    for c3d in sorted((trc_session / "mocap").glob("*.c3d")):
        m = load_c3d(c3d)
        write_trc(c3d.with_suffix(".trc"), m.labels, m.positions_m, m.time_s,
                  rate_hz=m.rate_hz, first_frame=m.first_frame)
        c3d.unlink()
        text = text.replace(f"mocap/{c3d.name}", f"mocap/{c3d.stem}.trc")
    assert ".c3d" not in text
    manifest.write_text(text)

    assert main(["validate", str(trc_session)]) == 0
    out_c3d, out_trc = tmp_path / "run_c3d", tmp_path / "run_trc"
    opts = ["--quiet", "--variants", "noH"]
    assert main(["run", str(c3d_session), "--out", str(out_c3d), *opts]) == 0
    assert main(["run", str(trc_session), "--out", str(out_trc), *opts]) == 0, \
        capsys.readouterr().err
    tables = sorted(p.name for p in out_c3d.glob("*.csv"))
    assert tables, "the run wrote no tables"
    for name in tables:
        a = pd.read_csv(out_c3d / name)
        b = pd.read_csv(out_trc / name)
        # TRC holds mm to 6 decimals and times to the microsecond: the tables agree to 0.01 mm
        pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=0, atol=0.01)
    # run.json records whether the installed versions match constraints.txt
    import json

    cons = json.loads((out_trc / "run.json").read_text())["constraints"]
    assert cons["file"].endswith("constraints.txt") and isinstance(cons["match"], bool)
    assert cons["checked"] > 10 and (cons["match"] == (cons["mismatches"] == {}))
