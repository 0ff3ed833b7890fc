"""Left/right swap detection of limb chains in the fusion filter.

A Kinect 2 seen from the side cannot tell front from back: for a fraction of a second it may
report the left leg (or arm) where the right one is and vice versa, with its tracking state
still "Tracked". A swapped chain measured by one camera pulls the fused skeleton by the
distance between the two limbs (15-40 cm), far more than any noise; the innovation gate alone
cannot fix it (it drops the chain, or not, frame by frame, and never puts it back where it
belongs).

Rule (per camera ``s``, per chain pair ``c`` — legs hip-knee-ankle-foot, arms
shoulder-elbow-wrist — per frame):

1. **Reference.** For every joint ``j`` of the pair, the reference is the filter's prediction
   ``h_j(x)`` with its covariance ``B_j = H_j P H_j^T`` combined (information form, per joint,
   3x3) with the *other* cameras' measurements of that joint at this frame (as corrected by
   their own current swap state): ``C_j = (B_j^-1 + sum_o R_oj^-1)^-1``,
   ``m_j = C_j (B_j^-1 h_j + sum_o R_oj^-1 z_oj)``. Cross-joint correlations are ignored.
2. **Two hypotheses.** ``d_straight = sum_j (z_sj - m_j)^T (C_j + R_sj)^-1 (z_sj - m_j)`` over
   the joints of both chains, and ``d_swapped`` the same with camera ``s``'s left and right
   chains exchanged. ``delta = d_straight - d_swapped`` is twice the log-likelihood ratio
   of "swapped" against "straight" (Gaussian, equal determinants up to the tracking levels).
3. **Hysteresis.** A chain pair that is not swapped becomes swapped when
   ``delta > on_threshold`` (default 13.8: a likelihood ratio of 1000); it stays swapped
   until ``delta < off_threshold`` (default 0: straight explains the camera better). Joints
   missing on either side of the pair are left out; fewer than two pairs of joints: no test.
   At most ``max(1, (S - 1) // 2)`` cameras may have a given chain swapped at one frame (one
   of two, one of three): when more qualify, the ones with the largest ``delta`` are kept.
   Without this rule two cameras can both "correct" a chain the prediction has mirrored, and
   the fused skeleton then stays mirrored after the episode.
4. **Handling.** While a pair is swapped, camera ``s``'s two chains are exchanged back
   (measurements and their information) before the sensors are combined (``rule =
   "exchange"``), or both chains of that camera are dropped from the frame (``rule =
   "drop"``).

Every rising edge of a pair's state is one swap episode; :attr:`SwapDetector.episodes` counts
them per camera and :attr:`SwapDetector.swapped` keeps the per-frame states.

The detector is a hook of :func:`kinect_eval.fusion.ekf.batch_filter` (``before_update``); the
statistic, the leave-one-out reference and the hysteresis are compiled
(:mod:`kinect_eval.fusion.kernels`: ``swap_sums``, ``leave_one_out_reference``, ``swap_decide``; the
3x3 systems solved in closed form).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from kinect_eval.errors import FusionError
from kinect_eval.fusion import kernels

__all__ = ["CHAIN_NAMES", "LIMB_CHAINS", "SWAP_RULES", "SwapDetector", "chain_indices"]

#: limb chains tested for a left/right exchange (joint stems; ``_l`` / ``_r`` appended)
LIMB_CHAINS: tuple[tuple[str, ...], ...] = (
    ("hip", "knee", "ankle", "foot"),
    ("shoulder", "elbow", "wrist"),
)
CHAIN_NAMES: tuple[str, ...] = ("leg", "arm")

SWAP_RULES = ("exchange", "drop")


def chain_indices(names: Sequence[str]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per chain pair, the indices of its left and of its right joints in ``names`` (only the
    stems present on both sides)."""
    ix = {n: i for i, n in enumerate(names)}
    out = []
    for chain in LIMB_CHAINS:
        left, right = [], []
        for stem in chain:
            if stem + "_l" in ix and stem + "_r" in ix:
                left.append(ix[stem + "_l"])
                right.append(ix[stem + "_r"])
        out.append((np.array(left, dtype=np.intp), np.array(right, dtype=np.intp)))
    return out


def _stacked_pairs(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(src, dst)`` of :func:`kinect_eval.fusion.kernels.joint_nis` for the joint pairs' (L, L),
    (R, R), (R, L) and (L, R) statistics, stacked in that order (:func:`kernels.swap_sums`)."""
    return (np.concatenate([left, right, right, left]),
            np.concatenate([left, right, left, right]))


class SwapDetector:
    """Per-frame left/right swap detection and correction (a ``batch_filter`` hook).

    Parameters
    ----------
    names : the J joints of the measurement vector (rows ``3j:3j+3``).
    n_sensors, n_frames : S and N of the run.
    on_threshold, off_threshold : the hysteresis on ``delta`` (module docstring).
    rule : ``"exchange"`` (put the chains back) or ``"drop"`` (leave them out).
    companions : ``(chain, left block, right block)``: further 3-row blocks of the
        measurement vector (after the J joints: segment-length rows) that are exchanged, or
        dropped, with that chain; they do not enter the test.

    Attributes (after the run)
    --------------------------
    swapped : ``(N, S, n_pairs)`` bool, the state used at each frame.
    delta : ``(N, S, n_pairs)`` the statistic (NaN when not tested).
    episodes : ``(S,)`` int, swap episodes per sensor (rising edges).
    """

    def __init__(self, names: Sequence[str], n_sensors: int, n_frames: int, *,
                 on_threshold: float = 13.8, off_threshold: float = 0.0,
                 rule: str = "exchange",
                 companions: Sequence[tuple[int, int, int]] = ()) -> None:
        if rule not in SWAP_RULES:
            raise FusionError(f"unknown swap rule {rule!r} (known: {', '.join(SWAP_RULES)})")
        if not off_threshold < on_threshold:
            raise FusionError("swap off_threshold must be below on_threshold")
        self.names = tuple(names)
        self.chains = chain_indices(self.names)
        # the blocks exchanged with each chain: its joints, then its companions
        self._moved = [(lf.copy(), rt.copy()) for lf, rt in self.chains]
        for c, bl, br in companions:
            lf, rt = self._moved[c]
            self._moved[c] = (np.append(lf, bl), np.append(rt, br))
        self.rule = rule
        self.on = float(on_threshold)
        self.off = float(off_threshold)
        C = len(self.chains)
        self.state = np.zeros((n_sensors, C), dtype=bool)
        self.swapped = np.zeros((n_frames, n_sensors, C), dtype=bool)
        self.delta = np.full((n_frames, n_sensors, C), np.nan)
        self.episodes = np.zeros(n_sensors, dtype=np.int64)
        self.max_swapped = max(1, (n_sensors - 1) // 2)
        # all chains' pairs at once (one compiled call per pass, statistics)
        lefts = [lr[0] for lr in self.chains]
        rights = [lr[1] for lr in self.chains]
        self._left = np.concatenate(lefts).astype(np.int64) if lefts else np.zeros(0, np.int64)
        self._right = (np.concatenate(rights).astype(np.int64) if rights
                       else np.zeros(0, np.int64))
        self._chain_of_pair = np.repeat(np.arange(len(lefts), dtype=np.int64),
                                        [len(x) for x in lefts]) if lefts else np.zeros(
                                            0, np.int64)
        self._src, self._dst = _stacked_pairs(self._left, self._right)

    # ---------------------------------------------------------------- helpers
    def _apply(self, z: np.ndarray, info: np.ndarray, state: np.ndarray) -> None:
        """Exchange (or drop) the swapped chains of ``z``/``info`` ``(S, J, 3)`` in place."""
        for c, (left, right) in enumerate(self._moved):
            for s in np.flatnonzero(state[:, c]):
                if self.rule == "exchange":
                    for a in (z, info):
                        tmp = a[s, left].copy()
                        a[s, left] = a[s, right]
                        a[s, right] = tmp
                else:
                    info[s, left] = 0.0
                    info[s, right] = 0.0

    def statistics(self, z: np.ndarray, r: np.ndarray, ref: np.ndarray, C: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``d_straight``, ``d_swapped`` and the number of joint pairs tested, per sensor and
        chain pair: ``(S, n_chains)`` arrays (module docstring; one compiled call).

        z : ``(S, J, 3)`` each sensor's measurements; r : ``(S, J)`` their isotropic variances
        (``inf`` or NaN = missing); ref, C : the reference mean and covariance, per sensor
        (``(S, J, 3)``, ``(S, J, 3, 3)``: the leave-that-sensor-out reference) or shared
        (``(J, 3)``, ``(J, 3, 3)``: the prediction)."""
        if ref.ndim == 2:  # shared by the sensors
            ref, C = ref[None], C[None]
        f = np.ascontiguousarray
        return kernels.swap_sums(
            f(z, dtype=float), f(r, dtype=float), f(ref, dtype=float), f(C, dtype=float),
            self._src, self._dst, self._left, self._right, self._chain_of_pair,
            len(self.chains))

    def _decide(self, raw_z: np.ndarray, r: np.ndarray, ref: np.ndarray,
                Cref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """New state, delta and rising edges from the references (hysteresis + the at-most
        rule), starting from the current state; vectorised over sensors and chains (a chain
        without joints is never tested, so it stays straight)."""
        if not self._left.size:
            S = raw_z.shape[0]
            return (self.state.copy(), np.full((S, len(self.chains)), np.nan),
                    np.zeros((S, len(self.chains)), dtype=bool))
        d_st, d_sw, npair = self.statistics(raw_z, r, ref, Cref)
        return kernels.swap_decide(
            d_st, d_sw, npair, self.state, self.on, self.off, self.max_swapped)

    def before_update(self, frame: object) -> None:
        """Test every sensor's chain pairs against the prediction and the other sensors,
        update the hysteresis state and correct ``frame.z`` / ``frame.info`` in place."""
        k = int(frame.k)  # type: ignore[attr-defined]
        z = frame.z.reshape(frame.z.shape[0], -1, 3)  # type: ignore[attr-defined]
        info = frame.info.reshape(z.shape)  # type: ignore[attr-defined]
        S, J, _ = z.shape
        raw_z, raw_info = z.copy(), info.copy()
        h = np.asarray(frame.h).reshape(J, 3)  # type: ignore[attr-defined]
        B = frame.joint_covariance()  # type: ignore[attr-defined]  # (J, 3, 3)
        with np.errstate(divide="ignore"):
            r = np.where(raw_info[:, :, 0] > 0, 1.0 / np.where(raw_info[:, :, 0] > 0,
                                                                raw_info[:, :, 0], 1.0), np.inf)
        # pass 1: every camera against the prediction alone (shared by all sensors)
        state1, deltas, rising = self._decide(raw_z, r, h, B)
        if S > 1:
            # pass 2: against the prediction and the other cameras, these corrected by pass 1
            cz, ci = raw_z.copy(), raw_info.copy()
            self._apply(cz, ci, state1)
            iso = np.ascontiguousarray(ci[:, :, 0])  # (S, J) isotropic information (0 = absent)
            ref, Cref = kernels.leave_one_out_reference(
                np.ascontiguousarray(B, dtype=float), np.ascontiguousarray(h, dtype=float),
                cz, iso)
            new, deltas, rising = self._decide(raw_z, r, ref, Cref)
        else:
            new = state1
        self.delta[k] = deltas
        self.episodes += rising.sum(axis=1)
        self.state = new
        self.swapped[k] = new
        if new.any():
            self._apply(z, info, new)

    def counts(self, sensor_ids: Sequence[str]) -> dict[str, dict[str, int]]:
        """Per sensor: swap episodes and frames with at least one chain exchanged."""
        frames = self.swapped.any(axis=2).sum(axis=0)
        return {sid: {"episodes": int(self.episodes[s]), "frames": int(frames[s])}
                for s, sid in enumerate(sensor_ids)}
