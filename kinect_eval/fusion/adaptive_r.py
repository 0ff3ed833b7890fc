"""Measurement noise estimated from the data: residual-based adaptive R.

The fixed R of the paper's variants (``sigma_tracked_m``, ``sigma_inferred_m``, the per-joint
scales of ``[fusion.joint_sigma_scale]``) are numbers someone chose. Variant option ``_ar``
replaces them by an estimate from the trial itself, frame by frame (causal, so the same code
runs on line):

* **What is estimated.** For every sensor ``s``, joint ``j`` and axis ``a`` of the working
  frame (anterior, superior, right), a scale ``alpha_sja`` of the configured R: the filter
  uses ``R_sja = alpha_sja * R0_sj`` where ``R0_sj`` is the configured variance of sensor
  ``s``'s joint at that frame (tracking level, heuristics and per-joint scales kept). One
  scale per sensor is the default (``[fusion] ar_per_sensor = true``): two cameras of unequal
  quality need their own. With ``pool_sensors=True`` the sensors share one scale per joint
  and axis (the mean of their ``u`` at each frame): with two sensors only the sum of their
  variances is identifiable from their disagreement, so pooling keeps the configured ratio
  between them and estimates only the size.
* **The rule** (covariance matching on the post-fit residual, Mehra 1972 / Mohamed & Schwarz
  1999): after each update, with the residual ``eps = z_s - h(x+)`` (linearised:
  ``h(x+) = h(x-) + H (x+ - x-)``) and ``B+ = H_j P+ H_j^T``, ``E[eps_a^2] = R_a - B+_aa``
  for a consistent filter, so ``u = (eps_a^2 + B+_aa) / R0_sj`` estimates ``alpha``. The
  estimate is an exponentially weighted mean of ``u`` over the frames that used the row
  (time constant ``time_constant_s``, default 5 s), started from ``alpha = 1`` with the
  weight of ``prior_s`` seconds (default 1 s) of data.
* **The pelvis keeps its R.** The rows of the state-blind joints (``[fusion]
  state_blind_joints``: spine base and hips) are not scaled: their configured R, a tenth of
  the others' SD, holds the fused pelvis (hence the evaluation's body frame) on the cameras'
  pelvis; scaled up to the cameras' real disagreement, the limbs pull the hips through the
  kinematic chain and the body frame tilts (on a tuning seed the Kinect 2 body-frame
  improvement over the -80 deg camera fell from +17 % to -9 % that way).
* **Floor and ceiling.** ``alpha`` is kept in ``[alpha_min, alpha_max]`` (defaults 0.01 and
  100: the SD between a tenth and ten times the configured one), so a joint can neither take
  over the filter nor vanish from it. Rows the gate removed, or chains the swap detector
  dropped, do not enter the estimate (a swap would otherwise inflate R and hide the next
  one).

The estimator is a hook of :func:`kinect_eval.fusion.ekf.batch_filter`: ``before_update`` scales
``frame.info`` by ``1/alpha``, ``after_update`` learns from the frame. Vectorised over sensors,
joints and axes: a few elementwise operations and one ``(m, n) @ (n,)`` product per frame.
"""

from __future__ import annotations

import math

import numpy as np

from kinect_eval.errors import FusionError

__all__ = ["AdaptiveR"]


class AdaptiveR:
    """Residual-based adaptive scale of R (a ``batch_filter`` hook; module docstring).

    Parameters
    ----------
    n_sensors, n_rows : S and m (= 3 J) of the run.
    dt_s : nominal frame interval (s), to turn the time constants into frame counts.
    time_constant_s, prior_s : forgetting time constant and weight of the initial alpha = 1.
    alpha_min, alpha_max : floor and ceiling of the scale.
    fixed_rows : ``(m,)`` bool, rows kept at the configured R (alpha 1): the fusion passes
        the pelvis joints (``[fusion] state_blind_joints``), whose small configured R is a
        modelling choice (the fused body frame on the cameras' pelvis), not a noise level.
    pool_sensors : one alpha per sensor, joint and axis (False, the default, as
        ``[fusion] ar_per_sensor = true``) or one per joint and axis shared by the sensors.

    Attributes
    ----------
    alpha : ``(S, m)`` current scale (identical rows when pooled).
    """

    def __init__(self, n_sensors: int, n_rows: int, dt_s: float, *,
                 time_constant_s: float = 5.0, prior_s: float = 1.0,
                 alpha_min: float = 0.01, alpha_max: float = 100.0,
                 pool_sensors: bool = False, fixed_rows: np.ndarray | None = None) -> None:
        for name, v in (("time_constant_s", time_constant_s), ("prior_s", prior_s),
                        ("dt_s", dt_s), ("alpha_min", alpha_min), ("alpha_max", alpha_max)):
            if not (math.isfinite(v) and v > 0):
                raise FusionError(f"adaptive R: {name} must be a positive number, got {v!r}")
        if not alpha_min < 1.0 < alpha_max:
            raise FusionError("adaptive R: need alpha_min < 1 < alpha_max")
        self.lam = math.exp(-dt_s / time_constant_s)  # forgetting factor per used frame
        self.alpha_min, self.alpha_max = float(alpha_min), float(alpha_max)
        self.pool = bool(pool_sensors)
        shape = (1 if self.pool else n_sensors, n_rows)
        w0 = prior_s / dt_s
        self.weight = np.full(shape, w0 * (1.0 - self.lam))  # normalised EW weight of prior
        self.acc = self.weight.copy()  # EW sum of u (alpha=1 prior)
        self.alpha = np.ones((n_sensors, n_rows))
        self._info0 = np.zeros((n_sensors, n_rows))
        #: rows whose R is kept as configured (alpha = 1): the pelvis of ``state_blind_joints``
        self.fixed = (np.zeros(n_rows, dtype=bool) if fixed_rows is None
                      else np.asarray(fixed_rows, dtype=bool).copy())

    def before_update(self, frame: object) -> None:
        info = frame.info  # type: ignore[attr-defined]
        self._info0[...] = info  # configured information 1/R0 of this frame
        info /= self.alpha

    def after_update(self, frame: object) -> None:
        used = frame.info_used > 0  # type: ignore[attr-defined]
        if not used.any():
            return
        H = frame.H  # type: ignore[attr-defined]
        dx = frame.x_post - frame.x  # type: ignore[attr-defined]
        h_post = frame.h + H @ dx  # type: ignore[attr-defined]
        eps = frame.z - h_post  # type: ignore[attr-defined]  # (S, m)
        # diagonal of H P+ H^T (the rows' posterior variances)
        bpost = np.sum((H @ frame.P_post) * H, axis=1)  # type: ignore[attr-defined]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(used, (eps * eps + bpost[None]) * self._info0, 0.0)
        if self.pool:
            cnt = used.sum(axis=0, keepdims=True)
            u_s = u.sum(axis=0, keepdims=True)
            upd = cnt > 0
            mean_u = np.where(upd, u_s / np.maximum(cnt, 1), 0.0)
        else:
            upd = used
            mean_u = u
        lam = self.lam
        self.acc = np.where(upd, lam * self.acc + (1.0 - lam) * mean_u, self.acc)
        self.weight = np.where(upd, lam * self.weight + (1.0 - lam), self.weight)
        a = np.clip(self.acc / self.weight, self.alpha_min, self.alpha_max)
        a[:, self.fixed] = 1.0
        self.alpha[...] = a  # broadcasts over sensors when pooled
