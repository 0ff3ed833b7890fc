"""``kinect-eval markerset suggest``: a marker set proposed from a file's labels."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinect_eval.cli.main import main
from kinect_eval.reference.markersets import known_marker_sets, load_marker_set
from kinect_eval.reference.suggest import suggest_marker_set


def test_isb_labels_with_a_typo_and_a_missing_marker(tmp_path: Path) -> None:
    isb = load_marker_set("isb_qualisys")
    labels = [lab for k in isb.labels for lab in isb.labels_of(k)]
    labels += ["L_FM1", "L_FM5", "R_FM1", "R_FM5"]
    labels = ["Anna:" + ("L_FLE_" if lab == "L_FLE" else lab) for lab in labels
              if lab != "R_HME"]
    s = suggest_marker_set(labels, [load_marker_set(n) for n in known_marker_sets()],
                           source="anna.c3d")
    assert s.template == "isb_qualisys"
    assert "knee_lat_l" in s.guessed and "elbow_med_r" in s.absent
    assert 'knee_lat_l = "Anna:L_FLE_"  # EDIT' in s.text
    assert '# elbow_med_r = "R_HME"  # EDIT: not in the file' in s.text
    path = tmp_path / "anna.toml"
    path.write_text(s.text, encoding="utf-8")
    ms = load_marker_set(path)            # the proposal is a valid marker-set file
    assert ms.labels["asis_l"] == "Anna:L_IAS" and ms.virtual["toe_l"] == ("Anna:L_FM1",
                                                                             "Anna:L_FM5")
    assert not ms.has("elbow_med_r") and ms.has("elbow_med_l")


def test_suggest_on_a_real_sacrum_file(real_data: Path, tmp_path: Path, capsys) -> None:
    from kinect_eval.io.c3d import load_c3d
    from kinect_eval.reference.centres import reference_joint_centres

    c3d = real_data / "gaitalytics" / "test_small.c3d"
    out = tmp_path / "lab.toml"
    assert main(["markerset", "suggest", str(c3d), "-o", str(out)]) == 0
    assert "template plugin_gait_sacr" in capsys.readouterr().err
    jc = reference_joint_centres(load_c3d(c3d), load_marker_set(out))
    assert np.isfinite(jc.joint("hip_l")).mean() > 0.5


def test_suggest_on_a_missing_file_is_one_error(tmp_path: Path, capsys) -> None:
    assert main(["markerset", "suggest", str(tmp_path / "none.c3d")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "none.c3d" in err and "Traceback" not in err
