"""Left/right swap detection (kinect_eval.fusion.swaps): the statistic against an independent
computation, the hook on hand-made frames, and the fusion of a side camera with swap episodes."""

from __future__ import annotations

import numpy as np
import pytest

from kinect_eval.errors import FusionError
from kinect_eval.fusion.swaps import SwapDetector, chain_indices

NAMES = ("spine_base", "spine_mid", "neck", "head", "shoulder_l", "shoulder_r",
         "elbow_l", "elbow_r", "wrist_l", "wrist_r", "hip_l", "hip_r",
         "knee_l", "knee_r", "ankle_l", "ankle_r", "foot_l", "foot_r")


def _skeleton() -> np.ndarray:
    """A standing skeleton, legs and arms well apart (x anterior, y up, z right)."""
    p = {
        "spine_base": (0, 1.0, 0), "spine_mid": (0, 1.25, 0), "neck": (0, 1.55, 0),
        "head": (0, 1.7, 0), "shoulder_l": (0, 1.5, -0.18), "shoulder_r": (0, 1.5, 0.18),
        "elbow_l": (0, 1.3, -0.35), "elbow_r": (0.1, 1.25, 0.25),
        "wrist_l": (0.1, 1.1, -0.45), "wrist_r": (0.3, 1.2, 0.3),
        "hip_l": (0, 0.95, -0.09), "hip_r": (0, 0.95, 0.09),
        "knee_l": (0.05, 0.55, -0.2), "knee_r": (0.1, 0.55, 0.12),
        "ankle_l": (0, 0.12, -0.3), "ankle_r": (0, 0.12, 0.15),
        "foot_l": (0.14, 0.05, -0.32), "foot_r": (0.14, 0.05, 0.17),
    }
    return np.array([p[n] for n in NAMES], dtype=float)


def mirror_permutation(names, pairs):
    """``(J,)`` joint permutation exchanging the left and right joints of the chain pairs
    ``pairs`` (indices into LIMB_CHAINS): how the tests make a swapped camera."""
    perm = np.arange(len(names))
    ch = chain_indices(names)
    for c in pairs:
        left, right = ch[c]
        perm[left], perm[right] = right, left
    return perm


def test_chain_indices_and_mirror():
    ch = chain_indices(NAMES)
    ix = {n: i for i, n in enumerate(NAMES)}
    assert [NAMES[i] for i in ch[0][0]] == ["hip_l", "knee_l", "ankle_l", "foot_l"]
    assert [NAMES[i] for i in ch[1][1]] == ["shoulder_r", "elbow_r", "wrist_r"]
    perm = mirror_permutation(NAMES, [0])
    assert perm[ix["knee_l"]] == ix["knee_r"] and perm[ix["knee_r"]] == ix["knee_l"]
    assert perm[ix["elbow_l"]] == ix["elbow_l"]  # arms untouched
    assert perm[ix["spine_base"]] == ix["spine_base"]


def test_statistic_matches_a_direct_computation():
    rng = np.random.default_rng(3)
    x = _skeleton()
    J = len(NAMES)
    z = np.stack([x + rng.normal(0, 0.01, x.shape), x + rng.normal(0, 0.01, x.shape)])
    z[0] = z[0][mirror_permutation(NAMES, [0])]  # sensor 0: legs exchanged
    r = np.full((2, J), 0.02 ** 2)
    r[1, 3] = np.inf  # a missing joint outside the chains changes nothing
    ref = np.stack([x, x])
    A = rng.normal(0, 0.01, (2, J, 3, 3))
    C = A @ A.transpose(0, 1, 3, 2) + 1e-4 * np.eye(3)
    left, right = chain_indices(NAMES)[0]
    st, sw, npair = (a[:, 0] for a in SwapDetector(NAMES, 2, 1).statistics(z, r, ref, C))
    for s in range(2):
        d_st = d_sw = 0.0
        for a, b in zip(left, right, strict=True):
            for src, dst in ((a, a), (b, b)):
                nu = z[s, src] - ref[s, dst]
                d_st += nu @ np.linalg.inv(C[s, dst] + r[s, src] * np.eye(3)) @ nu
            for src, dst in ((b, a), (a, b)):
                nu = z[s, src] - ref[s, dst]
                d_sw += nu @ np.linalg.inv(C[s, dst] + r[s, src] * np.eye(3)) @ nu
        assert st[s] == pytest.approx(d_st, rel=1e-10)
        assert sw[s] == pytest.approx(d_sw, rel=1e-10)
    assert list(npair) == [4, 4]
    assert st[0] - sw[0] > 100  # swapped sensor: the exchange explains it
    assert st[1] - sw[1] < -100  # straight sensor


def test_leave_one_out_reference_matches_a_direct_computation():
    """The pass-2 reference (compiled) against the information-form combination written
    here: the prediction with the other sensors' measurements."""
    from kinect_eval.fusion import kernels
    rng = np.random.default_rng(4)
    S, J = 3, 5
    A = rng.normal(0, 0.05, (J, 3, 3))
    B = A @ A.transpose(0, 2, 1) + 1e-3 * np.eye(3)
    h = rng.normal(size=(J, 3))
    z = rng.normal(size=(S, J, 3))
    iso = rng.uniform(10, 1000, (S, J))
    iso[1, 2] = 0.0  # absent
    m, C = kernels.leave_one_out_reference(B, h, z, iso)
    for s in range(S):
        for j in range(J):
            others = [o for o in range(S) if o != s]
            Bj = B[j] + 1e-12 * np.eye(3)  # the documented regularisation
            info = np.linalg.inv(Bj) + sum(iso[o, j] for o in others) * np.eye(3)
            want_C = np.linalg.inv(info)
            want_m = want_C @ (np.linalg.solve(Bj, h[j])
                               + sum(iso[o, j] * z[o, j] for o in others))
            np.testing.assert_allclose(C[s, j], want_C, rtol=1e-8, atol=1e-14)
            np.testing.assert_allclose(m[s, j], want_m, rtol=1e-8, atol=1e-12)


class _Frame:
    """The part of kinect_eval.fusion.ekf.Frame the detector reads."""

    def __init__(self, k: int, h: np.ndarray, B: np.ndarray, z: np.ndarray,
                 info: np.ndarray) -> None:
        self.k, self.h, self._B, self.z, self.info = k, h, B, z, info

    def joint_covariance(self) -> np.ndarray:
        return self._B


def _frame(k: int, x: np.ndarray, zs: list[np.ndarray], sd: float = 0.02) -> _Frame:
    J = x.shape[0]
    B = np.broadcast_to(0.01 ** 2 * np.eye(3), (J, 3, 3)).copy()
    z = np.stack([q.reshape(-1) for q in zs])
    info = np.full(z.shape, 1.0 / sd ** 2)
    return _Frame(k, x.reshape(-1), B, z, info)


def test_hook_exchanges_the_swapped_camera_back_with_hysteresis():
    x = _skeleton()
    legs = mirror_permutation(NAMES, [0])
    det = SwapDetector(NAMES, 2, 6)
    seq = [False, True, True, True, False, False]
    for k, sw in enumerate(seq):
        z0 = x[legs] if sw else x.copy()
        f = _frame(k, x, [z0, x.copy()])
        det.before_update(f)
        # after the hook, sensor 0's measurement is straight again
        np.testing.assert_allclose(f.z[0].reshape(-1, 3), x, atol=1e-12)
        np.testing.assert_allclose(f.z[1].reshape(-1, 3), x, atol=1e-12)
    assert det.swapped[:, 0, 0].tolist() == seq
    assert not det.swapped[:, 1].any() and not det.swapped[:, 0, 1].any()
    assert det.episodes.tolist() == [1, 0]
    assert det.counts(["a", "b"]) == {"a": {"episodes": 1, "frames": 3},
                                       "b": {"episodes": 0, "frames": 0}}


def test_hook_drop_rule_and_bad_arguments():
    x = _skeleton()
    det = SwapDetector(NAMES, 2, 1, rule="drop")
    f = _frame(0, x, [x[mirror_permutation(NAMES, [1])], x.copy()])
    det.before_update(f)
    info = f.info.reshape(2, -1, 3)[:, :, 0]
    arms = [NAMES.index(n) for n in ("shoulder_l", "shoulder_r", "elbow_l", "elbow_r",
                                     "wrist_l", "wrist_r")]
    assert (info[0, arms] == 0).all() and (info[1] > 0).all()
    assert (np.delete(info[0], arms) > 0).all()
    with pytest.raises(FusionError, match="swap rule"):
        SwapDetector(NAMES, 2, 1, rule="flip")
    with pytest.raises(FusionError, match="off_threshold"):
        SwapDetector(NAMES, 2, 1, on_threshold=1.0, off_threshold=2.0)


def test_two_cameras_agreeing_against_the_prediction_do_not_both_flip():
    """If the prediction is the mirrored one, at most one camera is 'corrected' (the
    at-most rule); with the other camera straight the reference of pass 2 wins."""
    x = _skeleton()
    legs = mirror_permutation(NAMES, [0])
    det = SwapDetector(NAMES, 2, 1)
    f = _frame(0, x[legs], [x.copy(), x.copy()])  # prediction mirrored, cameras straight
    det.before_update(f)
    assert det.swapped[0, :, 0].sum() <= 1


def _side_cameras_with_swaps():
    from kinect_eval.fusion.engine import FUSED_JOINTS, SensorStream, load_model

    model = load_model()
    kin = model.kinematics()
    t = np.arange(330) / 30.0
    x = np.tile(model.default_x, (t.size, 1))
    for side in ("l", "r"):
        x[:, model.index(f"hip_abduction_{side}")] = 0.25
        x[:, model.index(f"shoulder_abduction_{side}")] = 0.7
        x[:, model.index(f"elbow_flexion_{side}")] = 0.8
    x[:, model.index("knee_flexion_r")] = 0.4 + 0.3 * np.sin(2 * np.pi * 0.4 * t)
    x[:, model.index("hip_flexion_l")] = 0.3 * (1 - np.cos(2 * np.pi * 0.3 * t))
    truth = np.stack([kin.positions(xx) for xx in x])
    rng = np.random.default_rng(11)
    n = t.size
    legs = mirror_permutation(FUSED_JOINTS, [0])
    arms = mirror_permutation(FUSED_JOINTS, [1])
    swapped = np.zeros(n, dtype=bool)
    cams = []
    for sid in ("left", "right"):
        pos = truth + rng.normal(0, 0.02, truth.shape)
        if sid == "left":  # swap episodes: 0.5-0.8 s, legs twice, arms once
            for (a, b), perm in (((60, 80), legs), ((150, 175), legs), ((240, 262), arms)):
                pos[a:b] = pos[a:b][:, perm]
                swapped[a:b] = True
        cams.append(SensorStream(sid, "kinect2", FUSED_JOINTS, t, pos,
                                 np.full((n, 18), 2, np.int8), np.full(n, 2.5),
                                 np.full(n, 1.4), np.ones(n)))
    return model, truth, cams, swapped


@pytest.mark.parametrize("lengths", [[], ["clavicle_l", "clavicle_r"]])
def test_fusion_with_swap_handling_beats_both_side_cameras(uniform, lengths):
    from kinect_eval.fusion.engine import fuse

    model, truth, cams, swapped = _side_cameras_with_swaps()
    # with the clavicle length rows too (the shipped protocol's): a swapped arm exchanges them
    cfg = uniform(length_measurements=lengths)

    def err(p: np.ndarray) -> float:
        return float(np.linalg.norm(p - truth, axis=2)[30:].mean())

    plain = fuse(cams, model, "noH", cfg)
    res = fuse(cams, model, "noH_swap", cfg)
    det = res.swapped[:, 0].any(axis=1)
    tp = int((det & swapped).sum())
    recall = tp / swapped.sum()
    precision = tp / max(int(det.sum()), 1)
    assert recall >= 0.9 and precision >= 0.9, (recall, precision)
    assert not res.swapped[:, 1].any()  # the straight camera is never flagged
    assert res.swaps == {"left": {"episodes": 3, "frames": int(det.sum())},
                         "right": {"episodes": 0, "frames": 0}}
    e_left, e_right = err(cams[0].positions_m), err(cams[1].positions_m)
    e_fused, e_plain = err(res.positions_m), err(plain.positions_m)
    assert e_fused < min(e_left, e_right), (e_fused, e_left, e_right)
    assert e_fused < e_plain
    # without swaps the option changes nothing
    clean = [cams[1], cams[1].__class__(**{**cams[1].__dict__, "sensor_id": "right2"})]
    a, b = fuse(clean, model, "noH", cfg), fuse(clean, model, "noH_swap", cfg)
    assert not b.swapped.any()
    np.testing.assert_allclose(a.positions_m, b.positions_m, atol=1e-9)


def test_hysteresis_holds_between_the_thresholds():
    """A statistic between off and on keeps each camera in its state: a swapped one stays
    swapped, a straight one straight; above on a straight one switches, below off a swapped
    one comes back (the compiled decision, on statistics built here)."""
    from kinect_eval.fusion import kernels

    on, off = 13.8, 0.0
    between = 0.5 * (on + off)
    st = np.array([[between], [between], [off - 1.0], [on + 0.1]])
    sw = np.zeros_like(st)
    npair = np.full(st.shape, 4, np.int64)
    state = np.array([[True], [False], [True], [False]])
    new, deltas, rising = kernels.swap_decide(st, sw, npair, state, on, off, 4)
    assert new[:, 0].tolist() == [True, False, False, True]
    assert rising[:, 0].tolist() == [False, False, False, True]
    np.testing.assert_allclose(deltas[:, 0], st[:, 0])
    # exactly at the thresholds: on is strict (> on), off is not (>= off)
    st2 = np.array([[on], [off]])
    new2, _, _ = kernels.swap_decide(st2, np.zeros_like(st2), np.full((2, 1), 4, np.int64),
                                     np.array([[False], [True]]), on, off, 2)
    assert new2[:, 0].tolist() == [False, True]
