"""Which clock offset each camera gets (kinect_eval.alignment.clocks): groups, stated offsets,
hardware sync, recording runs, and the untrusted-estimate policy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinect_eval.alignment.clocks import estimate_clock, resolve_trial_offsets
from kinect_eval.alignment.timealign import FEATURE_JOINTS, alignment_pair
from kinect_eval.errors import CalibrationError
from kinect_eval.io.resources import load_layout
from kinect_eval.recordings import JointCentres, SkeletonRecording
from kinect_eval.session.manifest import SensorSpec, Session, SyncGroupSpec, TrialSpec

FRAME = 1 / 30


def _motion(rng, t):
    p = np.zeros((t.size, len(FEATURE_JOINTS), 3))
    for j in range(len(FEATURE_JOINTS)):
        for c in range(3):
            for _ in range(4):
                f = rng.uniform(0.15, 1.2)
                p[:, j, c] += 0.15 * rng.uniform(0.3, 1.0) * np.sin(
                    2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    return p + rng.normal(scale=0.3, size=(1, len(FEATURE_JOINTS), 3))


def _scene(rng, offsets, noise_m, static=False, seconds=20.0):
    """Mocap reference at 100 Hz and one Azure camera per offset (camera minus mocap)."""
    t = np.arange(0.0, seconds, 0.01)
    p = _motion(rng, t)
    if static:
        p = np.repeat(p[:1], t.size, axis=0)
    ref = JointCentres(names=FEATURE_JOINTS, time_s=t, positions_m=p)
    lay = load_layout("azure_26")
    recs = {}
    for k, (sid, off) in enumerate(offsets.items()):
        inst = np.arange(1.0, seconds - 1.0, FRAME) + 0.004 * k
        pos = np.full((inst.size, lay.n_joints, 3), np.nan)
        r = Rotation.from_euler("y", 80 * k - 80, degrees=True).as_matrix()
        for j, name in enumerate(FEATURE_JOINTS):
            q = np.stack([np.interp(inst, t, p[:, j, c]) for c in range(3)], axis=1)
            pos[:, lay.canonical_index(name)] = q @ r.T + noise_m[k] * rng.standard_normal(
                q.shape)
        recs[sid] = SkeletonRecording("azure_kinect", lay, inst + off,
                                      pos, np.full(pos.shape[:2], -1, np.int8),
                                      has_state=False)
    return ref, recs


def _session(sensors, trials, groups=()):
    return Session(root=Path("/s"), manifest_path=Path("/s/session.toml"), name="S",
                   protocol_path=Path("/p.toml"), subject=None, marker_set="m",
                   measurements={}, sensors=tuple(sensors), trials=tuple(trials),
                   sync_groups=tuple(groups))


def _sensors(group="chain", n=3):
    return [SensorSpec(f"az{k}", "azure_kinect", None, 80.0 * k - 80, sync_group=group)
            for k in range(n)]


def _trial(offsets=None, run=None):
    return TrialSpec("t1", "squat", Path("/s/t1.c3d"),
                     {f"az{k}": Path(f"/s/{k}.json") for k in range(3)},
                     dict(offsets or {}), recording_run=run)


def test_a_group_gets_one_joint_estimate(rng):
    """Three cameras on one clock: one offset for all, from the pooled correlation; the
    noisiest camera alone is worse than the group."""
    true = 0.137
    ref, recs = _scene(rng, {f"az{k}": true for k in range(3)}, noise_m=[0.01, 0.01, 0.08])
    got = resolve_trial_offsets(_session(_sensors(), [_trial()]), _trial(), ref, recs,
                                max_offset_s=0.3)
    offs = {c.offset_s for c in got.values()}
    assert len(offs) == 1
    (off,) = offs
    assert abs(off - true) < 0.005
    c = got["az0"]
    assert c.source == "estimated" and c.pooled == "group of 3" and c.clock == "group:chain"
    assert c.ci_s[0] <= off <= c.ci_s[1]
    assert set(c.members) == {"az0", "az1", "az2"}
    alone = abs(c.members["az2"] - true)
    assert abs(off - true) <= alone + 1e-9


def test_cameras_without_a_group_are_estimated_alone(rng):
    ref, recs = _scene(rng, {"az0": 0.05, "az1": -0.12, "az2": 0.2}, noise_m=[0.01] * 3)
    sess = _session(_sensors(group=None), [_trial()])
    got = resolve_trial_offsets(sess, _trial(), ref, recs, max_offset_s=0.3)
    for sid, true in (("az0", 0.05), ("az1", -0.12), ("az2", 0.2)):
        assert got[sid].pooled == "camera"
        assert abs(got[sid].offset_s - true) < 0.005


def test_a_stated_offset_serves_its_whole_group(rng):
    ref, recs = _scene(rng, {f"az{k}": 0.1 for k in range(3)}, noise_m=[0.01] * 3)
    trial = _trial({"az1": 0.1})
    got = resolve_trial_offsets(_session(_sensors(), [trial]), trial, ref, recs,
                                max_offset_s=0.3)
    assert got["az1"].source == "manifest"
    assert got["az0"].source == got["az2"].source == "manifest (group)"
    assert got["az0"].offset_s == 0.1


def test_a_hardware_synchronised_group_is_not_estimated(rng):
    ref, recs = _scene(rng, {f"az{k}": 0.2 for k in range(3)}, noise_m=[0.01] * 3)
    sess = _session(_sensors(), [_trial()], [SyncGroupSpec("chain", True, 0.0125)])
    got = resolve_trial_offsets(sess, _trial(), ref, recs, max_offset_s=0.3)
    assert {c.offset_s for c in got.values()} == {0.0125}
    assert {c.source for c in got.values()} == {"mocap_sync"}


def test_an_untrusted_estimate_is_used_or_stops_the_run(rng):
    """Static trial: the estimate cannot be trusted. 'use' keeps it (or the raw clocks when
    not found) and says so; 'stop' names the trial and sensors and asks for the offset."""
    ref, recs = _scene(rng, {f"az{k}": 0.1 for k in range(3)}, noise_m=[0.005] * 3,
                       static=True)
    sess = _session(_sensors(), [_trial()])
    got = resolve_trial_offsets(sess, _trial(), ref, recs, max_offset_s=0.3)
    c = got["az0"]
    assert not c.trusted
    assert c.action in ("used although untrusted", "raw clocks (not found)")
    if c.source == "not found":
        assert c.offset_s == 0.0
    with pytest.raises(CalibrationError, match=r"trial t1: .*az0, az1, az2.*time_offsets_s"):
        resolve_trial_offsets(sess, _trial(), ref, recs, max_offset_s=0.3,
                              on_untrusted="stop")


def test_a_recording_run_estimate_is_shared(rng):
    """Trials of one recording run: the caller pools them; each trial uses the run's."""
    true = -0.08
    ref1, recs1 = _scene(rng, {f"az{k}": true for k in range(3)}, noise_m=[0.02] * 3,
                         seconds=8.0)
    ref2, recs2 = _scene(rng, {f"az{k}": true for k in range(3)}, noise_m=[0.02] * 3,
                         seconds=8.0)
    pairs = [alignment_pair(ref1, r) for r in recs1.values()]
    pairs += [alignment_pair(ref2, r) for r in recs2.values()]
    run_est = estimate_clock(pairs, max_offset_s=0.3)
    assert run_est.n_pairs == 6 and abs(run_est.offset_s - true) < 0.005
    trial = _trial(run="r1")
    got = resolve_trial_offsets(_session(_sensors(), [trial]), trial, ref1, recs1,
                                max_offset_s=0.3, run_estimates={"group:chain": run_est})
    assert got["az0"].offset_s == run_est.offset_s
    assert got["az0"].pooled.startswith("run r1")
