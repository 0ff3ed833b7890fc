"""Fusion benchmark: frames of a 30 Hz recording processed per second, one process, full model.

Usage: ``python bench/run_bench.py [--out reports/bench.json] [--frames 3000] [--repeats 5]``

A synthetic trial made by the human model itself (smooth motion of every observable angle,
noisy joint centres from 2 or 3 sensors with the paper's heuristic inputs) is fused with the
paper's "Fusion H"; each figure is the best of ``--repeats`` runs (the machine is shared).
Keys: ``ekf_frames_per_s_2_sensors``, ``ekf_frames_per_s_3_sensors`` (variant H, with the
calibrated default R: the cameras' noise estimated from the streams,
``[fusion] noise = "session"``), ``ekf_fixed_r_frames_per_s_2_sensors`` (the same with the
paper's fixed R, ``noise = "protocol"``),
``rts_frames_per_s`` (variant H_rts, forward filter plus backward pass, 2 sensors), plus
``gate_frames_per_s_2_sensors`` (H_gate), ``cv_frames_per_s_2_sensors`` (H_cv) and
``rts_backward_frames_per_s`` (the backward pass alone).

When biorbd is installed (``pip install -e '.[bench]'``), the same 3,000-frame trajectory's
joint centres (one sensor) are also reconstructed by biorbd's ``KalmanReconsMarkers`` on the
same model written as a bioMod (one segment per pinocchio joint, 55 DoF: the root translation,
the 31 angles and the 21 length joints; one marker per joint centre), interleaved with the
2-sensor Fusion H runs: ``biorbd_frames_per_s`` and ``ratio_vs_biorbd_2_sensors``. Without
biorbd these keys are absent and the bench says why. ``reports/bench.json`` is updated key by
key (other scripts add sections to it), written atomically.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from kinect_eval.fusion import ekf
from kinect_eval.fusion.engine import FUSED_JOINTS, FusionConfig, SensorStream, fuse, load_model
from kinect_eval.io.atomic import write_text

RATE_HZ = 30.0


def synthetic_streams(n_frames: int, n_sensors: int, seed: int = 0) -> list[SensorStream]:
    model = load_model()
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / RATE_HZ
    x = np.tile(model.default_x, (n_frames, 1))
    for i in range(model.n_root, model.n_root + model.n_angles):
        if model.observable[i]:
            f, ph = rng.uniform(0.1, 0.8), rng.uniform(0, 2 * np.pi)
            x[:, i] = 0.4 * np.sin(2 * np.pi * f * t + ph)
    for name in ("knee_flexion_r", "knee_flexion_l", "elbow_flexion_r", "elbow_flexion_l"):
        x[:, model.index(name)] = 0.7 + 0.5 * np.sin(2 * np.pi * 0.4 * t + rng.uniform(0, 6))
    x = np.clip(x, model.lower, model.upper)
    kin = model.kinematics()
    pts = np.stack([kin.positions(xx) for xx in x])
    out = []
    for s in range(n_sensors):
        p = pts + rng.normal(0.0, 0.03, pts.shape)
        level = np.where(rng.random((n_frames, 18)) < 0.9, 2, 1).astype(np.int8)
        level[rng.random((n_frames, 18)) < 0.02] = 0
        out.append(SensorStream(
            f"k{s}", "kinect2", FUSED_JOINTS, t + rng.uniform(-0.005, 0.005), p, level,
            np.full(n_frames, 2.5) + 0.3 * s, np.full(n_frames, 0.2 + 0.5 * s),
            np.full(n_frames, 0.8),
        ))
    return out


def frames_per_s(streams: list[SensorStream], variant: str, repeats: int,
                 noise: str = "session") -> float:
    """Frames per second of ``fuse`` (best of ``repeats``); ``noise``: the default
    ``"session"`` includes estimating the cameras' noise from the streams, ``"protocol"`` is
    the fixed R of the paper's constants."""
    model = load_model()
    cfg = dataclasses.replace(FusionConfig(), noise=noise)
    n = streams[0].n_frames
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fuse(streams, model, variant, cfg)
        best = min(best, time.perf_counter() - t0)
    return n / best


def rts_backward_frames_per_s(n_frames: int, repeats: int) -> float:
    model = load_model()
    n = int(model.observable.sum())
    rng = np.random.default_rng(1)
    A = rng.normal(size=(n, n))
    P = A @ A.T / n + np.eye(n)
    Pf = np.broadcast_to(P, (n_frames, n, n)).copy()
    xf = rng.normal(size=(n_frames, n))
    Q = np.full((n_frames, n), 1e-3)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        ekf.rts_smooth(xf, Pf, Q)
        best = min(best, time.perf_counter() - t0)
    return n_frames / best


def biomod_text(model) -> str:
    """The human model as a bioMod: one 1-DoF segment per pinocchio joint (identity
    placements, as in the pinocchio model), a marker at each joint-centre point."""
    pm = model.pin_model
    names = [str(pm.names[i]) for i in range(len(pm.names))]
    lines = ["version 4", ""]
    axis = {"RX": ("rotations", "x"), "RY": ("rotations", "y"), "RZ": ("rotations", "z"),
            "PX": ("translations", "x"), "PY": ("translations", "y"),
            "PZ": ("translations", "z")}
    for jid in range(1, pm.njoints):
        shortname = pm.joints[jid].shortname()  # e.g. JointModelRX
        kind, ax = axis[shortname.replace("JointModel", "")]
        lines += [f"segment {names[jid]}"]
        parent = pm.parents[jid]
        if parent > 0:
            lines += [f"    parent {names[parent]}"]
        lines += [f"    {kind} {ax}", "    mass 1", "    inertia", "        0.01 0 0",
                  "        0 0.01 0", "        0 0 0.01", "endsegment", ""]
    for p, jid in zip(model.point_names, model.point_joints, strict=True):
        lines += [f"marker {p}", f"    parent {names[jid]}", "    position 0 0 0",
                  "endmarker", ""]
    return "\n".join(lines)


def biorbd_side_by_side(
    two: list[SensorStream], repeats: int
) -> tuple[dict[str, float], str]:
    """Interleaved timing of biorbd's KalmanReconsMarkers (one sensor's joint centres) and
    Fusion H (2 sensors) on the same trajectory; empty dict and the reason without biorbd."""
    try:
        import biorbd  # type: ignore[import-not-found]
    except ImportError as exc:
        return {}, f"biorbd not installed ({exc}); pip install -e '.[bench]' to compare"
    import tempfile

    model = load_model()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "human.bioMod"
        path.write_text(biomod_text(model))
        bmodel = biorbd.Model(str(path))
    if bmodel.nbMarkers() != len(model.point_names):
        return {}, "biorbd model build failed (marker count)"
    markers = two[0].positions_m  # (N, 18, 3)
    n = markers.shape[0]
    flat = np.ascontiguousarray(markers.reshape(n, -1))

    def run_biorbd() -> float:
        kalman = biorbd.KalmanReconsMarkers(bmodel, biorbd.KalmanParam(RATE_HZ))
        q = biorbd.GeneralizedCoordinates(bmodel)
        qd = biorbd.GeneralizedVelocity(bmodel)
        qdd = biorbd.GeneralizedAcceleration(bmodel)
        t0 = time.perf_counter()
        for k in range(n):
            kalman.reconstructFrame(bmodel, flat[k], q, qd, qdd)
        return time.perf_counter() - t0

    best_b = best_f = float("inf")
    for _ in range(repeats):
        best_b = min(best_b, run_biorbd())
        t0 = time.perf_counter()
        fuse(two, model, "H")
        best_f = min(best_f, time.perf_counter() - t0)
    return {"biorbd_frames_per_s": n / best_b,
            "ratio_vs_biorbd_2_sensors": best_b / best_f,
            "biorbd_run_ekf_frames_per_s_2_sensors": n / best_f}, (
        f"biorbd {biorbd.__version__} KalmanReconsMarkers, {bmodel.nbQ()} DoF, "
        f"{bmodel.nbMarkers()} markers, one sensor")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="reports/bench.json")
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    two = synthetic_streams(a.frames, 2)
    three = synthetic_streams(a.frames, 3, seed=1)
    fuse(two[:1], load_model(), "H")  # warm-up (imports, caches)
    res = {
        "ekf_frames_per_s_2_sensors": frames_per_s(two, "H", a.repeats),
        "ekf_fixed_r_frames_per_s_2_sensors": frames_per_s(two, "H", a.repeats, "protocol"),
        "ekf_frames_per_s_3_sensors": frames_per_s(three, "H", a.repeats),
        "rts_frames_per_s": frames_per_s(two, "H_rts", a.repeats),
        "gate_frames_per_s_2_sensors": frames_per_s(two, "H_gate", a.repeats),
        "cv_frames_per_s_2_sensors": frames_per_s(two, "H_cv", max(1, a.repeats // 2)),
        "rts_backward_frames_per_s": rts_backward_frames_per_s(a.frames, a.repeats),
    }
    with threadpool_limits(limits=1, user_api="blas"):
        side, why = biorbd_side_by_side(two, max(1, a.repeats // 2))
    res.update(side)
    print(f"biorbd: {why}")
    res = {k: round(v, 1) for k, v in res.items()}
    meta = {
        "frames": a.frames, "rate_hz": RATE_HZ, "repeats": a.repeats, "statistic": "best",
        "model": "colombel2020_human (46 states, 18 joint centres)",
        "python": sys.version.split()[0], "numpy": np.__version__,
        "machine": platform.machine(), "cpus": os.cpu_count(),
    }
    if side:
        meta["biorbd"] = why
    for k, v in res.items():
        print(f"{k}: {v:,.0f}")
    out = Path(a.out)
    doc: dict[str, object] = {}
    if out.exists():  # update key by key: other scripts add their own sections
        try:
            doc = json.loads(out.read_text())
        except (OSError, ValueError):
            doc = {}
    for k in ("biorbd_frames_per_s", "ratio_vs_biorbd_2_sensors",
              "biorbd_run_ekf_frames_per_s_2_sensors"):
        doc.pop(k, None)  # absent unless measured in this run
    old_meta = doc.get("meta")
    doc.update(res)
    doc["meta"] = {**(old_meta if isinstance(old_meta, dict) else {}), **meta}
    if not side and isinstance(doc["meta"], dict):
        doc["meta"].pop("biorbd", None)
    write_text(out, json.dumps(doc, indent=2) + "\n")
    print(f"written {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
