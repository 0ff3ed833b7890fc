"""End to end: a small simulated session through ``kinect-eval run``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from kinect_eval.alignment.calibration import calibrate_skeletons, rotation_angle
from kinect_eval.cli.main import cli, main
from kinect_eval.io.detect import load_skeleton
from kinect_eval.io.tables import read_joint_centres_csv
from kinect_eval.joints import RETAINED_JOINTS
from kinect_eval.pipeline.trial import RunContext, pooled_calibrations, register_trial
from kinect_eval.results import RunOptions
from kinect_eval.session.manifest_file import load_session
from kinect_eval.session.protocol_file import load_protocol
from kinect_eval.simulate import simulate_session

TASKS = ["squat", "waving"]


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("sim") / "session"
    simulate_session(root, protocol="colombel2020", seed=7, tasks=TASKS, repetitions=2)
    return root


@pytest.fixture(scope="module")
def run1(session, tmp_path_factory) -> Path:
    """The default run (--jobs = the usable cores), --quiet: no progress on stderr.
    --out is a symbolic link to an empty folder: its target is filled."""
    base = tmp_path_factory.mktemp("out")
    (base / "real").mkdir()
    out = base / "run1"
    out.symlink_to(base / "real")
    res = CliRunner().invoke(cli, ["run", str(session), "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    # --quiet: no progress (warnings about the data stay)
    assert all(ln.startswith("warning: ") for ln in res.stderr.splitlines()), res.stderr
    assert "frames fused" not in res.stderr and "report written" not in res.stderr
    assert out.is_symlink() and (base / "real" / "table2_joint_errors.csv").is_file()
    return out


def _independent_body(p: np.ndarray, names: list[str]) -> np.ndarray:
    """Body frame written again here, independently of kinect_eval.reference.bodyframe."""
    o = p[:, names.index("spine_base")]
    x = p[:, names.index("hip_l")] - p[:, names.index("hip_r")]
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    up = p[:, names.index("neck")] - o
    y = up - (up * x).sum(axis=1, keepdims=True) * x
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    z = np.cross(x, y)
    rel = p - o[:, None]
    return np.stack([(rel * a[:, None]).sum(axis=2) for a in (x, y, z)], axis=2)


def test_tables_have_the_contract_columns(run1):
    t2 = pd.read_csv(run1 / "table2_joint_errors.csv")
    assert list(t2.columns) == ["sensor_model", "source", "placement_deg", "variant", "joint",
                                "mean_mm", "sd_mm", "n_frames"]
    assert set(t2["joint"]) == set(RETAINED_JOINTS) | {"total"}
    assert set(t2["sensor_model"]) == {"kinect2", "azure_kinect"}
    fused = t2[t2["source"] == "fusion"]
    assert {"H", "noH"} <= set(fused["variant"])
    raw = t2[t2["source"] == "raw"]
    assert set(raw["placement_deg"]) == {-80.0, 0.0, 80.0}
    t3 = pd.read_csv(run1 / "table3_segment_lengths.csv")
    assert {"segment", "mean_mm", "sd_mm", "length_sd_mm", "n_frames"} <= set(t3.columns)
    assert len(set(t3["segment"]) - {"total"}) == 14
    imp = pd.read_csv(run1 / "improvements.csv")
    assert {"sensor_model", "variant", "placement_deg", "improvement_pct"} <= set(imp.columns)
    for name in ("figure4_segment_lengths.pdf", "figure4_segment_lengths.png", "report.pdf",
                 "run.json", "table2_by_task.csv", "table2_by_trial.csv"):
        assert (run1 / name).stat().st_size > 0
    assert list((run1 / "fused").glob("*_kinect2_H.c3d"))


def test_raw_errors_match_an_independent_computation(session, run1):
    """Raw Table 2 cells against body-frame errors computed here from the truth files."""
    s = load_session(session)
    cams = json.loads((session / "truth" / "cameras.json").read_text())
    t2 = pd.read_csv(run1 / "table2_joint_errors.csv")
    errs: dict[str, list[np.ndarray]] = {}
    for trial in s.trials:
        truth = read_joint_centres_csv(session / "truth" / f"{trial.id}_joints.csv")
        names = list(truth.names)
        for sensor in s.sensors:
            rec = load_skeleton(trial.recordings[sensor.id])
            off = cams["trials"][trial.id][sensor.id]["time_offset_s"]
            t = rec.time_s - off
            ok = (t >= truth.time_s[0]) & (t <= truth.time_s[-1])
            ref = np.stack([[np.interp(t[ok], truth.time_s, truth.positions_m[:, j, a])
                             for a in range(3)] for j in range(len(names))], axis=0)
            ref = ref.transpose(2, 0, 1)
            cam = rec.canonical(names)[ok]
            e = np.linalg.norm(_independent_body(cam, names) - _independent_body(ref, names),
                               axis=2)
            errs.setdefault(sensor.id, []).append(e[:, [names.index(j) for j in RETAINED_JOINTS]])
    for sensor in s.sensors:
        e = np.concatenate(errs[sensor.id]) * 1000
        mine = np.nanmean(e, axis=0)
        rows = t2[(t2["source"] == "raw") & (t2["sensor_model"] == sensor.model)
                  & (t2["placement_deg"] == sensor.placement_deg)].set_index("joint")
        got = rows.loc[list(RETAINED_JOINTS), "mean_mm"].to_numpy()
        # what separates the two: the reference from markers vs the truth (< 5 mm) and the
        # estimated vs the true clock offsets (measured on this session: at most 7.8 mm on a
        # joint, 0.8 mm on a total)
        np.testing.assert_allclose(got, mine, atol=9.0, err_msg=sensor.id)
        assert abs(rows.loc["total", "mean_mm"] - mine.mean()) < 1.5, sensor.id


def test_fusion_beats_each_raw_side_camera(run1):
    t2 = pd.read_csv(run1 / "table2_joint_errors.csv")
    tot = t2[t2["joint"] == "total"]
    for model in ("kinect2", "azure_kinect"):
        m = tot[tot["sensor_model"] == model]
        side = m[(m["source"] == "raw") & (m["placement_deg"].abs() == 80)]["mean_mm"]
        assert len(side) == 2
        # the paper's two variants, each against each side camera, by a margin (measured on
        # this session, seed 7, not a tuning seed: Kinect 2 +4.7 % to +37 %, Azure +25 % to +29 %)
        floor = {"kinect2": 3.0, "azure_kinect": 15.0}[model]
        for v in ("H", "noH"):
            fused = m[(m["source"] == "fusion") & (m["variant"] == v)]["mean_mm"].item()
            for raw in side:
                assert (raw - fused) / raw * 100 > floor, (model, v, fused, side.tolist())


def test_jobs_1_gives_the_same_tables_and_progress_lines(session, run1, tmp_path):
    """--jobs 1 against the default (2 workers on this machine): byte-identical tables.
    Without a terminal the progress is one line per finished trial with its time, the
    frames fused out of the total and an ETA, then the report line."""
    out = tmp_path / "run2"
    res = CliRunner().invoke(cli, ["run", str(session), "--out", str(out), "--jobs", "1"])
    assert res.exit_code == 0, res.output
    for name in ("table2_joint_errors.csv", "table3_segment_lengths.csv", "improvements.csv",
                 "table2_by_trial.csv", "table3_by_trial.csv", "table4_joint_angles.csv",
                 "table4_by_trial.csv", "table4_by_task.csv"):
        assert (out / name).read_bytes() == (run1 / name).read_bytes(), name
    fused = sorted(p.name for p in (out / "fused").iterdir())
    assert fused == sorted(p.name for p in (run1 / "fused").iterdir())
    for name in fused:
        assert (out / "fused" / name).read_bytes() == (run1 / "fused" / name).read_bytes()
    lines = res.stderr.splitlines()
    trial_lines = [ln for ln in lines if ln.startswith("trial ")]
    run = json.loads((out / "run.json").read_text())
    frames = sum(run["summary"]["per_trial"][0]["camera_frames"].values())  # > 0
    assert frames > 0
    assert len(trial_lines) == len(TASKS)
    import re

    counts = [re.search(r"([\d,]+)/([\d,]+) frames fused", ln) for ln in trial_lines]
    assert all(counts)
    done = [int(m.group(1).replace(",", "")) for m in counts if m]
    total = {int(m.group(2).replace(",", "")) for m in counts if m}
    assert len(total) == 1 and done == sorted(done) and done[-1] == total.pop()
    assert all(re.search(r"ETA \d+:\d\d", ln) for ln in trial_lines)
    assert re.search(r"trial (squat|waving) \d+\.\d s \(1/2 trials", trial_lines[0])
    assert any(ln.startswith("report written in") for ln in lines)


def test_terminal_progress_bar_shows_an_eta(capsys):
    from kinect_eval.cli.cmd_run import Progress

    bars = Progress(True, tty=True)
    bars("fusion", 0, 1000, "")
    bars("fusion", 400, 1000, "")
    bars("trial", 1, 2, "squat 1.0 s")
    bars("fusion", 1000, 1000, "")
    bars("report", 0, 4, "")
    bars("report", 4, 4, "run.json")
    bars.close()
    err = capsys.readouterr().err
    assert "ETA" in err and "frames" in err and "fusion" in err and "report" in err
    assert "trial squat 1.0 s (1/2 trials; 400/1,000 frames fused" in err
    quiet = Progress(False, tty=True)
    quiet("fusion", 0, 10, "")
    quiet.close()
    assert capsys.readouterr().err == ""


def test_workers_run_with_one_blas_thread(monkeypatch):
    """Even when the environment asks for 4 BLAS threads, the workers use one."""
    from concurrent.futures import ProcessPoolExecutor

    from kinect_eval.pipeline import run as pipeline
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")
    with pipeline._one_blas_thread_env(), ProcessPoolExecutor(
            max_workers=1, initializer=pipeline.worker_init) as pool:
        info = pool.submit(pipeline.blas_threads).result()
    assert info["env"] == {v: "1" for v in pipeline.BLAS_ENV_VARS}
    assert info["threads"] and all(n == 1 for n in info["threads"])
    import os

    assert os.environ["OPENBLAS_NUM_THREADS"] == "4"  # the caller's environment restored


def test_memory_refusal(session, tmp_path, monkeypatch, capsys):
    """A session needing more memory than the machine has is refused up front with the
    estimate; --force-memory (force_memory=True) runs it anyway."""
    from kinect_eval.errors import ResourceError
    from kinect_eval.pipeline.run import RunOptions, run_session

    monkeypatch.setenv("KINECT_EVAL_MEMORY_MB", "100")
    out = tmp_path / "mem"
    assert main(["run", str(session), "--out", str(out), "--quiet", "--jobs", "1"]) == 1
    err = capsys.readouterr().err
    assert "needs about" in err and "MB" in err and "only 100 MB" in err
    assert "--force-memory" in err and "Traceback" not in err
    assert not out.exists() and not [p for p in tmp_path.iterdir()]
    with pytest.raises(ResourceError):
        run_session(session, None, RunOptions(jobs=1), memory_limit_mb=50.0)


def test_report_pdf_has_its_pages(run1):
    pypdf = pytest.importorskip("pypdf")
    reader = pypdf.PdfReader(str(run1 / "report.pdf"))
    assert len(reader.pages) >= 6
    text = "".join(p.extract_text() for p in reader.pages)
    assert "±" in text and "Elbow L" in text


def test_run_json_is_enough_to_rerun(run1, session):
    run = json.loads((run1 / "run.json").read_text())
    assert {"parameters", "inputs", "versions", "timings_s"} <= set(run)
    import os

    assert run["parameters"]["options"]["jobs"] == len(os.sched_getaffinity(0))
    tm = run["timings_s"]
    assert {"validate", "evaluation", "tables", "figures", "pdf", "total"} <= set(tm)
    stages = {"loading", "reference", "alignment", "registration", "raw", "calibration",
              "fusion_H_kinect2", "fusion_noH_azure_kinect", "fused_files"}
    assert stages <= set(tm["stages"])
    for trial in TASKS:
        assert stages <= set(tm["per_trial"][trial])
    assert all(v >= 0 for v in tm["stages"].values())
    assert tm["total"] >= tm["evaluation"] + tm["figures"] + tm["pdf"]
    assert str((session / "session.toml").resolve()) in {str(Path(p).resolve())
                                                         for p in run["inputs"]}
    assert all(len(h) == 64 for h in run["inputs"].values())
    assert 50 < run["memory"]["peak_rss_mb"] < 4000  # the main process's own peak, MB


def test_broken_file_fails_early_and_writes_nothing(session, tmp_path, capsys):
    broken = tmp_path / "broken"
    shutil.copytree(session, broken)
    victim = sorted((broken / "kinect2").glob("*.csv"))[0]
    victim.write_text("time_s,body_id\nnot,a number\n")
    before = {p: p.stat().st_mtime_ns for p in broken.rglob("*") if p.is_file()}
    out = tmp_path / "out"
    assert main(["run", str(broken), "--out", str(out), "--quiet"]) != 0
    err = capsys.readouterr().err
    assert victim.name in err and "Traceback" not in err
    assert not out.exists()
    assert {p: p.stat().st_mtime_ns for p in broken.rglob("*") if p.is_file()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_refuses_a_non_empty_out_dir(session, tmp_path, capsys):
    out = tmp_path / "full"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["run", str(session), "--out", str(out), "--quiet"]) != 0
    assert "not empty" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "mine"


def test_world_frame_option(session, tmp_path):
    """--frame world: cameras registered to the mocap frame; errors include the registration,
    so they are no smaller than in the body frame for the side cameras."""
    from kinect_eval.pipeline.run import RunOptions, run_session

    res = run_session(session, None, RunOptions(frame="world", variants=("noH",)),
                      memory_limit_mb=10.0, force_memory=True)
    body = run_session(session, None, RunOptions(frame="body", variants=("noH",)))
    t_w = res.table2.set_index(["sensor_model", "source", "placement_deg", "variant", "joint"])
    t_b = body.table2.set_index(["sensor_model", "source", "placement_deg", "variant", "joint"])
    assert t_w.index.equals(t_b.index)
    hips = [i for i in t_w.index if i[1] == "raw" and i[4] in ("hip_l", "hip_r")]
    assert all(np.isfinite(t_w.loc[hips, "mean_mm"]))
    # the body frame removes the rigid registration error that world keeps
    gap = (t_w.loc[hips, "mean_mm"] - t_b.loc[hips, "mean_mm"]).to_numpy()
    # measured: +10.7 mm on average over the 12 raw hip cells, the lowest -2.2 mm
    assert gap.mean() > 5.0 and gap.min() > -5.0, gap


def test_improvements_are_against_the_fused_side_cameras(run1):
    imp = pd.read_csv(run1 / "improvements.csv")
    t2 = pd.read_csv(run1 / "table2_joint_errors.csv")
    assert set(imp["placement_deg"]) == {-80.0, 80.0}
    tot = t2[t2["joint"] == "total"]
    for _, r in imp.iterrows():
        same = tot["sensor_model"] == r["sensor_model"]
        raw = tot[same & (tot["source"] == "raw")
                  & (tot["placement_deg"] == r["placement_deg"])]["mean_mm"].item()
        fused = tot[same & (tot["variant"] == r["variant"])]["mean_mm"].item()
        assert r["improvement_pct"] == pytest.approx((raw - fused) / raw * 100, abs=1e-2)


def test_fused_cameras_are_calibrated_once_from_every_trial(run1, session):
    """--calibration cameras (default): each fused camera's transform onto its anchor comes
    from the skeletons of all the session's trials pooled (the cameras are static), so it is
    the same in every trial, and it is closer to the simulator's true camera poses than the
    worst trial calibrated alone (``--calibration cameras-per-trial``)."""
    run = json.loads((run1 / "run.json").read_text())
    per_trial = run["summary"]["per_trial"]
    cal = [t["calibration"] for t in per_trial]
    for sid in ("k2_p80", "az_p80"):
        infos = [c[sid] for c in cal]
        assert all(i["via"] == "skeletons" and i["pooled_trials"] == len(TASKS) for i in infos)
        assert len({i["residual_mm"] for i in infos}) == 1
    truth = json.loads((session / "truth" / "cameras.json").read_text())["sensors"]

    def true_rel(a, b):
        ra, rb = (np.array(truth[s]["rotation_cam_to_lab"]) for s in (a, b))
        return ra.T @ rb

    ctx = RunContext(session_dir=str(session), options=RunOptions(),
                     protocol=load_protocol("colombel2020"), max_offset_s=1.0)
    first = [register_trial(ctx, i) for i in range(len(TASKS))]
    pooled = pooled_calibrations(first)
    s = load_session(session)
    for a, b in (("k2_m80", "k2_p80"), ("az_m80", "az_p80")):
        r_true = true_rel(a, b)
        alone = []
        for tr, pt in zip(s.trials, per_trial, strict=True):
            ra = load_skeleton(tr.recordings[a], sensor_model=s.sensor(a).model)
            rb = load_skeleton(tr.recordings[b], sensor_model=s.sensor(b).model)
            toff = pt["time_offsets_s"]
            off = toff[b]["offset_s"] - toff[a]["offset_s"]
            alone.append(rotation_angle(
                calibrate_skeletons(ra, rb, time_offset_b_s=off).rotation.T @ r_true))
        assert pooled is not None
        assert rotation_angle(pooled[b][0].T @ r_true) <= max(alone)


def test_joint_angle_outputs(run1):
    """Table 4 and its breakdowns, the angle curves, the fused angles (the joint-centre angles
    of the fused joint centres as written, and the filter state's own angles)."""
    from kinect_eval.evaluation.angles import ANGLES, joint_angles
    from kinect_eval.fusion.engine import load_model

    cols = ["sensor_model", "source", "placement_deg", "variant", "angle", "mean_deg",
            "sd_deg", "rmse_deg", "mean_abs_deg", "n_frames"]
    t4 = pd.read_csv(run1 / "table4_joint_angles.csv")
    assert list(t4.columns) == cols
    assert set(t4["angle"]) == set(ANGLES) and set(t4["source"]) == {"raw", "fusion"}
    assert (t4["n_frames"] > 0).all() and (t4["rmse_deg"] >= t4["mean_abs_deg"]).all()
    np.testing.assert_allclose(t4["rmse_deg"] ** 2, t4["mean_deg"] ** 2 + t4["sd_deg"] ** 2,
                               rtol=1e-3, atol=2e-3)  # 3 decimals in the CSV
    assert list(pd.read_csv(run1 / "table4_by_trial.csv").columns) == ["trial", "task", *cols]
    by_task = pd.read_csv(run1 / "table4_by_task.csv")
    assert list(by_task.columns) == ["task", *cols] and set(by_task["task"]) == set(TASKS)
    for task in TASKS:
        for ext in ("pdf", "png"):
            assert (run1 / "figures" / f"{task}_angles.{ext}").stat().st_size > 10_000
    model = load_model()
    for path in sorted((run1 / "fused").glob("*_angles.csv")):
        ang = pd.read_csv(path)
        centres = read_joint_centres_csv(path.with_name(path.name.replace("_angles.csv", ".csv")))
        assert list(ang.columns) == ["time_s", *ANGLES,
                                     *(f"model_{a}" for a in model.angle_names)]
        np.testing.assert_allclose(ang["time_s"], centres.time_s, atol=1e-6)
        again = joint_angles(centres.positions_m, centres.names)  # from the written centres
        np.testing.assert_allclose(ang[list(ANGLES)].to_numpy(), again, atol=2e-3,
                                   err_msg=path.name)
        # the model's knee and elbow are hinges between straight segments: the joint-centre
        # flexion is the size of the state's angle
        for a in ("knee_flexion_r", "knee_flexion_l", "elbow_flexion_r", "elbow_flexion_l"):
            np.testing.assert_allclose(ang[a], ang[f"model_{a}"].abs(), atol=2e-3,
                                       err_msg=f"{path.name} {a}")
    pypdf = pytest.importorskip("pypdf")
    text = "".join(p.extract_text() for p in pypdf.PdfReader(str(run1 / "report.pdf")).pages)
    assert "Table 4: joint-angle error: Kinect 2" in text
    assert "Table 4: joint-angle error: Kinect 3 (Azure)" in text
    assert "Joint angles over time, trial squat" in text and "Knee flexion R" in text
