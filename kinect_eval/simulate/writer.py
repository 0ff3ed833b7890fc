"""Write a simulated session as a lab would: C3D, Kinect 2 CSV, Azure JSON, manifest, truth.

Every file goes through :mod:`kinect_eval.io` (the loaders' writers and the atomic helpers).
The folder is written whole or not at all: everything is written into a hidden temporary
folder beside ``out_dir``, which is renamed onto ``out_dir`` at the end.

Layout::

    session.toml
    mocap/<trial>.c3d                      markers, mm, the marker set's labels
    kinect2/<sensor>_<trial>.csv           the project's Kinect 2 CSV (m, TrackingState)
    azure/<sensor>_<trial>.json            offline_processor JSON (mm, SDK 0.9.2, 26 joints)
    truth/<trial>_joints.csv               true joint centres (mocap frame, mocap instants)
    truth/<trial>_segments.csv             true segment lengths (Table 3 segments)
    truth/cameras.json                     true camera poses, clock offsets, lost frames
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from kinect_eval.errors import OutputError
from kinect_eval.io.atomic import staged_folder, write_text
from kinect_eval.io.azure import write_azure_json
from kinect_eval.io.c3d import write_c3d
from kinect_eval.io.kinect2_csv import write_kinect2_csv
from kinect_eval.io.tables import write_joint_centres_csv, write_segment_lengths_csv
from kinect_eval.io.toml_out import dumps_toml
from kinect_eval.joints import CANONICAL_JOINTS
from kinect_eval.recordings import JointCentres, SkeletonRecording
from kinect_eval.segments import segment_lengths
from kinect_eval.session.manifest_file import write_manifest
from kinect_eval.simulate.recordings import SessionArrays
from kinect_eval.simulate.truth import TRUTH_JOINTS

__all__ = ["BODY_ID", "PROFILE_PROTOCOL", "REFERENCE_ORDER", "TRUTH_CSV_JOINTS", "manifest",
    "prepare_output", "truth_positions", "write_session"]

#: joints of the truth CSV: the reference's 17 first, then the other canonical joints
REFERENCE_ORDER = ("spine_base", "neck", "head", "shoulder_l", "shoulder_r", "elbow_l",
                   "elbow_r", "wrist_l", "wrist_r", "hip_l", "hip_r", "knee_l", "knee_r",
                   "ankle_l", "ankle_r", "foot_l", "foot_r")
TRUTH_CSV_JOINTS = REFERENCE_ORDER + tuple(j for j in CANONICAL_JOINTS if j not in REFERENCE_ORDER)
BODY_ID = {"kinect2": 72057594037931101, "azure_kinect": 1}
#: a stress profile's session carries its merged protocol under this name
PROFILE_PROTOCOL = "protocol.toml"


def prepare_output(out_dir: Path, force: bool) -> None:
    """Refuse a non-empty ``out_dir`` unless ``force``; a file in its place is refused."""
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(f"{out_dir}: exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not force:
        raise OutputError(f"{out_dir}: folder is not empty (use --force to replace it)")


def manifest(arrays: SessionArrays, name: str, files: dict[str, dict[str, str]],
             true_offsets: bool = False) -> dict[str, Any]:
    """The session.toml structure (schema of the session issue; the true clock offsets only
    when ``true_offsets``)."""
    proto = arrays.protocol
    meas = {"marker_diameter_mm": proto.marker_diameter_mm, **arrays.subject.measurements_mm()}
    sensors = []
    for s in proto.sensors:
        model = proto.models[s.model]
        sensors.append({"id": s.id, "model": s.model, "sdk_version": model.sdk_version,
                        "placement_deg": float(s.placement_deg)})
    trials = [{"id": tr.id, "task": tr.timing.task, "c3d": f"mocap/{tr.id}.c3d",
               "recordings": files[tr.id]} for tr in arrays.trials]
    if true_offsets:
        for t, tr in zip(trials, arrays.trials, strict=True):
            t["time_offsets_s"] = {sid: float(ct.offset_s) for sid, ct in tr.cameras.items()}
    return {
        "schema_version": 1,
        "session": {"name": name, "protocol": _protocol_ref(arrays),
                    "marker_set": proto.marker_set},
        "subject_measurements": meas,
        "sensors": sensors,
        "trials": trials,
    }


def _protocol_ref(arrays: SessionArrays) -> str:
    from kinect_eval.io.resources import data_dir

    if arrays.protocol.profile is not None:
        return PROFILE_PROTOCOL          # the merged protocol, written beside the manifest
    p = arrays.protocol.path.resolve()
    if p.parent == data_dir().resolve():
        return p.stem
    return str(p)


def _cameras_json(arrays: SessionArrays) -> dict[str, Any]:
    proto = arrays.protocol
    sensors = {}
    for s in proto.sensors:
        cam = arrays.cameras[s.id]
        sensors[s.id] = {
            "model": s.model, "placement_deg": s.placement_deg,
            "position_m": [round(float(v), 9) for v in cam.position_m],
            "rotation_cam_to_lab": [[round(float(v), 12) for v in row] for row in cam.rotation],
            "convention": "p_lab = rotation_cam_to_lab @ p_cam + position_m; p_cam in metres "
                          "in the camera's own axes (the layout's)",
            "rate_hz": float(proto.cameras["rate_hz"]),
            "clock_jitter_sd_s": proto.models[s.model].clock_jitter_sd_s,
            "white_sd_m": [float(v) for v in proto.models[s.model].white_sd_m],
        }
    trials = {}
    for tr in arrays.trials:
        trials[tr.id] = {
            sid: {"time_offset_s": round(ct.offset_s, 9), "n_frames": int(ct.time_s.size),
                  "n_lost": ct.n_lost, "n_burst_lost": ct.n_burst_lost,
                  "n_swapped": ct.n_swapped, "n_glitches": ct.n_glitches,
                  "swap_episodes": [[round(a, 6), round(b, 6), k] for a, b, k in ct.swap_episodes],
                  "first_instant_s": round(float(ct.instant_s[0]), 9)}
            for sid, ct in tr.cameras.items()}
    return {"seed": arrays.seed, "protocol": proto.name,
            "stature_m": round(arrays.subject.stature_m, 6),
            "time_offset_meaning": "camera stamp t_cam happened at mocap time t_cam - offset",
            "sensors": sensors, "trials": trials}


def write_session(arrays: SessionArrays, out_dir: str | Path, *, name: str = "S01",
                  force: bool = False, true_offsets: bool = False) -> Path:
    """Write the simulated session into ``out_dir`` (whole or not at all); returns the folder."""
    out = Path(out_dir)
    prepare_output(out, force)
    with staged_folder(out) as tmp:
        _write_all(arrays, tmp, name, true_offsets)
    return out


def _write_all(arrays: SessionArrays, root: Path, name: str, true_offsets: bool) -> None:
    proto = arrays.protocol
    files: dict[str, dict[str, str]] = {}
    idx = [TRUTH_JOINTS.index(j) for j in TRUTH_CSV_JOINTS]
    for tr in arrays.trials:
        write_c3d(root / "mocap" / f"{tr.id}.c3d", list(tr.marker_labels), tr.markers_m,
                  arrays.mocap_rate_hz, first_frame=1, units="mm")
        jc = JointCentres(names=TRUTH_CSV_JOINTS, time_s=tr.mocap_time_s,
                          positions_m=tr.truth.joints_m[:, idx], frame="mocap", source="truth")
        write_joint_centres_csv(root / "truth" / f"{tr.id}_joints.csv", jc)
        write_segment_lengths_csv(root / "truth" / f"{tr.id}_segments.csv", tr.mocap_time_s,
                                  segment_lengths(tr.truth.joints_m, TRUTH_JOINTS))
        files[tr.id] = {}
        for s in proto.sensors:
            ct = tr.cameras[s.id]
            model = proto.models[s.model]
            rec = SkeletonRecording(
                sensor_model=s.model, layout=ct.layout, time_s=ct.time_s,
                positions_m=ct.positions_m, state=ct.state, body_id=BODY_ID.get(s.model, 1),
                sdk_version=model.sdk_version, has_state=model.has_state)
            if model.file_format == "kinect2_csv":
                rel = f"kinect2/{s.id}_{tr.id}.csv"
                write_kinect2_csv(root / rel, rec)
            elif model.file_format == "azure_json":
                rel = f"azure/{s.id}_{tr.id}.json"
                write_azure_json(root / rel, rec, sdk_version=model.sdk_version)
            else:
                raise OutputError(f"sensor model {s.model!r}: unknown file format "
                                  f"{model.file_format!r}")
            files[tr.id][s.id] = rel
    if proto.profile is not None:
        write_text(root / PROFILE_PROTOCOL,
                   f"# {proto.path.stem} with the stress profile {proto.profile!r} merged in "
                   "(kinect_eval.io.toml_out)\n" + dumps_toml(proto.table))
    write_text(root / "truth" / "cameras.json",
               json.dumps(_cameras_json(arrays), indent=1, sort_keys=True) + "\n")
    write_manifest(root, manifest(arrays, name, files, true_offsets))


def truth_positions(arrays: SessionArrays, trial: str) -> np.ndarray:
    """``(N, J, 3)`` true joints of a trial in :data:`TRUTH_CSV_JOINTS` order (test helper)."""
    tr = next(t for t in arrays.trials if t.id == trial)
    return tr.truth.joints_m[:, [TRUTH_JOINTS.index(j) for j in TRUTH_CSV_JOINTS]]
