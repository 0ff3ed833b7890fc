import pytest

from kinect_eval.errors import MarkerSetError
from kinect_eval.reference.centres import LANDMARKS
from kinect_eval.reference.markersets import known_marker_sets, load_marker_set

PIG_39 = set(
    "LASI RASI LPSI RPSI LSHO RSHO LELB RELB LWRA RWRA LWRB RWRB LKNE RKNE LANK RANK LHEE RHEE "
    "LTOE RTOE C7 T10 CLAV STRN RBAK LFHD RFHD LBHD RBHD LUPA RUPA LFRM RFRM LTHI RTHI LTIB RTIB "
    "LFIN RFIN".split()
)


def test_shipped_sets():
    assert {"plugin_gait", "plugin_gait_medial", "plugin_gait_sacr"} <= set(known_marker_sets())
    medial = load_marker_set("plugin_gait_medial")
    assert set(medial.labels.values()) == PIG_39 | {"LELM", "RELM", "LKNM", "RKNM", "LMED", "RMED"}
    assert medial.has_medial and medial.has_psis and medial.missing_medial == ()
    assert medial.label("knee_med_l") == "LKNM" and medial.label("ankle_med_r") == "RMED"
    assert medial.label("elbow_med_l") == "LELM"
    plain = load_marker_set("plugin_gait")
    assert set(plain.labels.values()) == PIG_39
    assert not plain.has_medial and plain.missing_medial == ("elbow", "knee", "ankle")
    assert "LTHI" in plain.required_labels() and "LKNM" not in plain.required_labels()
    sacr = load_marker_set("plugin_gait_sacr")
    assert sacr.has_sacrum and not sacr.has_psis
    assert set(sacr.labels.values()) == (PIG_39 - {"LPSI", "RPSI"}) | {"SACR"}
    assert "SACR" in sacr.required_labels() and "LPSI" not in sacr.required_labels()
    # medial set needs the medial labels, not the wands
    req = medial.required_labels()
    assert {"LKNM", "RMED", "LELM"} <= set(req) and "LTHI" not in req
    assert medial.source is not None and medial.source.name == "plugin_gait_medial.toml"


def test_label_lookup_error():
    with pytest.raises(MarkerSetError, match="knee_med_l"):
        load_marker_set("plugin_gait").label("knee_med_l")


def test_unknown_name_lists_shipped():
    with pytest.raises(MarkerSetError, match="plugin_gait_medial"):
        load_marker_set("vicon_unknown")


def _write(tmp_path, body: str):
    p = tmp_path / "lab.toml"
    p.write_text(body, encoding="utf-8")
    return p


def test_own_file(tmp_path):
    p = _write(tmp_path, '[landmarks]\nasis_l = "L.ASIS"\nasis_r = "R.ASIS"\nsacrum = "S"\n')
    ms = load_marker_set(p)
    assert ms.name == "lab" and ms.required_labels() == ("L.ASIS", "R.ASIS", "S")
    assert ms.missing_medial == ()   # no lateral markers either: nothing approximated
    q = _write(tmp_path, '[landmarks]\nknee_lat_r = "RKNE"\nknee_med_r = "RKNM"\n'
                         'ankle_lat_r = "RANK"\n')
    assert load_marker_set(q).missing_medial == ("ankle",)


@pytest.mark.parametrize(
    ("body", "pattern"),
    [
        ('[landmarks]\nasis_l = "A"\nasis_r = "B"\nsacrum = "S"\nknee_lateral_l = "K"\n',
         "unknown landmark.*'knee_lateral_l'"),
        ('[landmarks]\nasis_l = "A"\nasis_r = "A"\nsacrum = "S"\n', "label 'A' is given to both"),
        ('[landmarks]\nasis_l = "A"\nasis_r = "B"\npsis_l = "P"\n', "'psis_l' and 'psis_r'"),
        ('[landmarks]\nasis_l = "A"\nasis_r = "B"\n', "pelvis needs"),
        ('[landmarks]\nasis_l = "A"\nasis_r = "B"\nsacrum = 3\n', "'sacrum' must map to a label"),
        ('name = "x"\n', "non-empty \\[landmarks\\]"),
        ('colour = "red"\n[landmarks]\nasis_l = "A"\n', "unknown key.*'colour'"),
        ('[landmarks\n', "not valid TOML"),
    ],
)
def test_bad_files_name_the_file(tmp_path, body, pattern):
    p = _write(tmp_path, body)
    with pytest.raises(Exception, match=pattern) as exc:
        load_marker_set(p)
    assert str(p) in str(exc.value)
    from kinect_eval.errors import KinectEvalError

    assert isinstance(exc.value, KinectEvalError)


def test_landmark_keys_cover_contract():
    contract = (
        "asis_l asis_r psis_l psis_r sacrum acromion_l acromion_r elbow_lat_l elbow_lat_r "
        "elbow_med_l elbow_med_r wrist_radial_l wrist_radial_r wrist_ulnar_l wrist_ulnar_r "
        "knee_lat_l knee_lat_r knee_med_l knee_med_r ankle_lat_l ankle_lat_r ankle_med_l "
        "ankle_med_r heel_l heel_r toe_l toe_r c7 clav strn t10 head_front_l head_front_r "
        "head_back_l head_back_r"
    ).split()
    assert set(contract) <= set(LANDMARKS)
