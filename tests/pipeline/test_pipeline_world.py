"""Out-of-sample world registration: the mean of the other trials' transforms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinect_eval.alignment.calibration import register_centres
from kinect_eval.joints import RETAINED_JOINTS
from kinect_eval.pipeline.trial import (
    RunContext,
    mean_transform,
    out_of_sample_registrations,
    score_fused_world,
)
from kinect_eval.results import FusedEval, RunOptions, TrialResult
from kinect_eval.session.protocol_file import load_protocol


def test_mean_transform_is_scipy_s_chordal_mean() -> None:
    rng = np.random.default_rng(3)
    base = Rotation.from_rotvec([0.3, -1.0, 0.5])
    rots = [base * Rotation.from_rotvec(rng.normal(0, 0.1, 3)) for _ in range(5)]
    w = rng.uniform(1, 5, 5)
    ts = rng.normal(0, 1, (5, 3))
    r, t = mean_transform([(x.as_matrix(), tt, ww) for x, tt, ww in zip(rots, ts, w,
                                                                         strict=True)])
    expected = Rotation.concatenate(rots).mean(weights=w).as_matrix()
    np.testing.assert_allclose(r, expected, atol=1e-9)
    np.testing.assert_allclose(t, (w[:, None] * ts).sum(0) / w.sum(), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_each_trial_gets_the_other_trials_transform_never_its_own() -> None:
    def tr(angle: float, x: float, n: float) -> tuple[np.ndarray, np.ndarray, float]:
        return Rotation.from_rotvec([0, 0, angle]).as_matrix(), np.array([x, 0, 0]), n

    own = {"a": {"cam": tr(0.1, 1.0, 10)}, "b": {"cam": tr(0.3, 2.0, 10)},
           "c": {"cam": tr(0.5, 6.0, 30)}}
    out = out_of_sample_registrations(own)
    assert out is not None
    r, t = out["a"]["cam"]
    er, et = mean_transform([own["b"]["cam"], own["c"]["cam"]])
    np.testing.assert_allclose(r, er)
    np.testing.assert_allclose(t, [(2.0 * 10 + 6.0 * 30) / 40, 0, 0])
    assert not np.allclose(out["a"]["cam"][1], own["a"]["cam"][1])
    assert out_of_sample_registrations({"only": own["a"]}) is None


def _fused(rng: np.random.Generator, rot: np.ndarray, t: np.ndarray, n: int = 60):
    """A fused skeleton (common frame) whose mocap-frame truth is ``R p + t``, and its eval."""
    names = list(RETAINED_JOINTS)
    ref = rng.normal(scale=[0.3, 0.2, 0.6], size=(1, len(names), 3)) + rng.normal(
        scale=0.05, size=(n, len(names), 3))
    pos = (ref - t) @ rot  # p = R^T (ref - t): exactly ref = R p + t
    reg = register_centres(pos, names, ref, names)
    np.testing.assert_allclose(reg.rotation, rot, atol=1e-9)  # noise free: exact
    np.testing.assert_allclose(reg.translation_m, t, atol=1e-9)
    zeros = np.zeros((n, len(names)))
    fe = FusedEval(sensor_model="kinect2", variant="H", sensors=("a", "b"), joint_err_m=zeros,
                   seg_len_m=zeros, seg_err_m=zeros, time_s=np.arange(n) / 30.0,
                   names=tuple(names), positions_mocap_m=None, n_gated=0,
                   joint_err_by_frame={"body": zeros},
                   own_registration=(reg.rotation, reg.translation_m, float(reg.points_used)),
                   positions_m=pos.astype(np.float32), reference_m=ref.astype(np.float32),
                   reference_names=tuple(names))
    return fe, pos, ref


def test_fused_skeletons_are_scored_with_the_other_trials_fused_registration(tmp_path) -> None:
    """Each fused variant is registered to the mocap like a camera: trial k is scored with
    the mean of the other trials' registrations of that fused skeleton, never its own."""
    rng = np.random.default_rng(5)
    poses = [(Rotation.from_rotvec([0, 0, a]).as_matrix(), np.array([x, 0.1, 0.9]))
             for a, x in ((0.50, 1.0), (0.52, 1.02), (0.47, 0.99))]
    made = [_fused(rng, r, t) for r, t in poses]
    trials = [TrialResult(trial_id=f"t{k}", task="squat", n_mocap_frames=60,
                          reference_notes=(), cameras=[], fused=[fe], calibration={})
              for k, (fe, _, _) in enumerate(made)]
    ctx = RunContext(session_dir=str(tmp_path), options=RunOptions(frame="world"),
                     protocol=load_protocol("colombel2020"), max_offset_s=1.0,
                     world_registration={})
    score_fused_world(ctx, trials)
    for k, (fe, pos, ref) in enumerate(made):
        others = [made[o][0].own_registration for o in range(3) if o != k]
        rot, t = mean_transform(others)  # type: ignore[arg-type]
        expected = np.linalg.norm(pos @ rot.T + t - ref, axis=2)  # written again here
        np.testing.assert_allclose(fe.joint_err_by_frame["world"], expected, atol=1e-5)
        np.testing.assert_allclose(fe.joint_err_m, expected, atol=1e-5)  # --frame world
        assert fe.joint_err_by_frame["world"].mean() > 1e-3  # not its own (exact) transform
        assert fe.positions_m is None and fe.reference_m is None  # released
        assert fe.positions_mocap_m is not None  # no output folder: kept, mocap frame


def test_fused_angles_are_scored_in_the_out_of_sample_world_frame(tmp_path) -> None:
    """The fused skeleton's trunk inclination is measured after its out-of-sample
    registration to the mocap (the other trials' mean transform), against the mocap's +Z;
    its errors are that angle minus the reference's, both computed again here."""
    rng = np.random.default_rng(9)
    names = ["spine_base", *RETAINED_JOINTS]
    poses = [(Rotation.from_rotvec(v).as_matrix(), np.array([x, 0.1, 0.9]))  # tilted apart
             for v, x in (([0.1, -0.2, 0.5], 1.0), ([0.2, -0.1, 0.58], 1.03),
                          ([0.0, -0.3, 0.44], 0.98))]
    made = []
    for rot, t in poses:
        ref = rng.normal(scale=[0.3, 0.2, 0.6], size=(1, len(names), 3)) + rng.normal(
            scale=0.05, size=(40, len(names), 3))
        pos = (ref - t) @ rot
        reg = register_centres(pos, names, ref, names)
        zeros = np.zeros((40, len(RETAINED_JOINTS)))
        made.append((FusedEval(
            sensor_model="kinect2", variant="H", sensors=("a", "b"), joint_err_m=zeros,
            seg_len_m=zeros, seg_err_m=zeros, time_s=np.arange(40) / 30.0, names=tuple(names),
            positions_mocap_m=None, n_gated=0, joint_err_by_frame={"body": zeros},
            own_registration=(reg.rotation, reg.translation_m, float(reg.points_used)),
            positions_m=pos.astype(np.float32), reference_m=ref.astype(np.float32),
            reference_names=tuple(names)), pos, ref))
    trials = [TrialResult(trial_id=f"t{k}", task="squat", n_mocap_frames=40,
                          reference_notes=(), cameras=[], fused=[fe], calibration={})
              for k, (fe, _, _) in enumerate(made)]
    ctx = RunContext(session_dir=str(tmp_path), options=RunOptions(), world_registration={},
                     protocol=load_protocol("colombel2020"), max_offset_s=1.0)
    score_fused_world(ctx, trials)

    def inclination(p: np.ndarray) -> np.ndarray:
        v = p[:, names.index("neck")] - p[:, names.index("spine_base")]
        return np.degrees(np.arccos(v[:, 2] / np.linalg.norm(v, axis=1)))

    ref32 = [r.astype(np.float32).astype(float) for _, _, r in made]
    for k, (fe, pos, _) in enumerate(made):
        rot, t = mean_transform([made[o][0].own_registration for o in range(3)  # type: ignore
                                 if o != k])
        world = pos.astype(np.float32).astype(float) @ rot.T + t
        assert fe.angles_deg is not None and fe.angle_err_deg is not None
        np.testing.assert_allclose(fe.angles_deg[:, 0], inclination(world), atol=1e-3)
        np.testing.assert_allclose(fe.angle_err_deg[:, 0],
                                   inclination(world) - inclination(ref32[k]), atol=1e-3)
        assert np.abs(fe.angle_err_deg[:, 0]).mean() > 0.05  # not its own (exact) transform
