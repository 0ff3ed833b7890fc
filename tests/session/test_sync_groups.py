"""Synchronisation groups and recording runs in the session manifest."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from kinect_eval.session.manifest_file import (
    ManifestProblems,
    dump_manifest,
    load_session,
    manifest_structure,
)

BASE = """\
schema_version = 1
[session]
protocol = "protocols/tiny.toml"
marker_set = "plugin_gait_medial"
[[sensors]]
id = "az_0"
model = "azure_kinect"
placement_deg = 0.0
sync_group = "chain"
[[sensors]]
id = "az_m80"
model = "azure_kinect"
placement_deg = -80.0
sync_group = "chain"
[[sensors]]
id = "k2_0"
model = "kinect2"
placement_deg = 0.0
[[trials]]
id = "squat"
task = "squat"
c3d = "squat.c3d"
recordings = { az_0 = "a.json", az_m80 = "b.json", k2_0 = "c.csv" }
recording_run = "run1"
[[trials]]
id = "tilt"
task = "tilt"
c3d = "tilt.c3d"
recordings = { az_0 = "d.json", az_m80 = "e.json", k2_0 = "f.csv" }
recording_run = "run1"
"""


def _dir(tmp_path: Path, text: str) -> Path:
    d = tmp_path / "S"
    (d / "protocols").mkdir(parents=True)
    (d / "protocols" / "tiny.toml").write_text('name = "tiny"\n')
    (d / "session.toml").write_text(text)
    return d


def _problems(tmp_path: Path, text: str) -> list[str]:
    with pytest.raises(ManifestProblems) as ei:
        load_session(_dir(tmp_path, text))
    return ei.value.problems


def test_groups_and_runs_parse(tmp_path):
    s = load_session(_dir(tmp_path, BASE))
    assert s.sensor("az_0").sync_group == "chain"
    assert s.sensor("k2_0").sync_group is None
    assert s.clock_of("az_0") == s.clock_of("az_m80") == "group:chain"
    assert s.clock_of("k2_0") == "sensor:k2_0"
    assert s.sync_group("chain").mocap_sync is False
    assert s.known_group_offset("az_0") is None
    assert [t.recording_run for t in s.trials] == ["run1", "run1"]


def test_hardware_synchronised_group(tmp_path):
    text = BASE + '[[sync_groups]]\nid = "chain"\nmocap_sync = true\noffset_s = 0.0125\n'
    s = load_session(_dir(tmp_path, text))
    assert s.sync_group("chain").mocap_sync
    assert s.known_group_offset("az_m80") == 0.0125
    assert s.known_group_offset("k2_0") is None
    text0 = BASE + '[[sync_groups]]\nid = "chain"\nmocap_sync = true\n'
    assert load_session(_dir(tmp_path / "b", text0)).known_group_offset("az_0") == 0.0


def test_round_trip_keeps_groups_and_runs(tmp_path):
    text = BASE + '[[sync_groups]]\nid = "chain"\nmocap_sync = true\noffset_s = 0.01\n'
    s = load_session(_dir(tmp_path, text))
    again = tomllib.loads(dump_manifest(manifest_structure(s)))
    assert again["sensors"][0]["sync_group"] == "chain"
    assert "sync_group" not in again["sensors"][2]
    assert again["trials"][1]["recording_run"] == "run1"
    assert again["sync_groups"] == [{"id": "chain", "mocap_sync": True, "offset_s": 0.01}]


@pytest.mark.parametrize("extra, expected", [
    ('[[sync_groups]]\nid = "chian"\n',
     "session.toml: sync_groups[0].id: no sensor names sync group 'chian' in its sync_group "
     "(groups named: chain); did you mean 'chain'?"),
    ('[[sync_groups]]\nid = "chain"\noffset_s = 0.01\n',
     "session.toml: sync_groups[0].offset_s: a known offset needs mocap_sync = true"),
    ('[[sync_groups]]\nid = "chain"\nmocap_sync = "yes"\n',
     "session.toml: sync_groups[0].mocap_sync: must be true or false, not a string ('yes')"),
    ('[[sync_groups]]\nid = "chain"\nmocap_synced = true\n',
     "session.toml: sync_groups[0].mocap_synced: unknown key (did you mean 'mocap_sync'?"),
    ('[[sync_groups]]\nid = "chain"\n[[sync_groups]]\nid = "chain"\n',
     "session.toml: sync_groups[1].id: duplicate sync group id 'chain' (also sync_groups[0])"),
    ('[[sync_groups]]\nid = "chain"\noffset_s = "0.1"\nmocap_sync = true\n',
     "session.toml: sync_groups[0].offset_s: must be a number"),
])
def test_group_problems_name_file_and_key(tmp_path, extra, expected):
    problems = _problems(tmp_path, BASE + extra)
    assert any(p.startswith(expected) for p in problems), problems


def test_bad_sync_group_and_run_ids(tmp_path):
    text = BASE.replace('sync_group = "chain"', 'sync_group = "a chain"', 1).replace(
        'recording_run = "run1"', 'recording_run = 1', 1)
    problems = _problems(tmp_path, text)
    assert any(p.startswith("session.toml: sensors[0].sync_group: 'a chain' is not a valid "
                            "group id") for p in problems), problems
    assert any(p.startswith("session.toml: trials[0].recording_run: must be a string")
               for p in problems), problems
