"""What ``run.json`` records about a run: versions, input checksums, timings, the summary.

:func:`versions` (the project and its numeric libraries), :func:`sha256_file` and
:func:`input_files` (every file the run read), :func:`timings_block` (``timings_s``),
:func:`run_summary` and :func:`clock_summary` (``summary``), :func:`jsonable` (numpy and paths
to JSON types, NaN to null, an infinity to the string "inf" / "-inf"). Reading a file to
hash it is the only file access here.
"""

from __future__ import annotations

import hashlib
import math
import platform
import time
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from kinect_eval import __version__
from kinect_eval.alignment import timealign as ta
from kinect_eval.results import RunOptions, TrialResult
from kinect_eval.session.manifest import Session

__all__ = ["clock_summary", "input_files", "jsonable", "run_summary", "sha256_file", "timed",
    "timings_block", "versions"]


def versions() -> dict[str, str]:
    out = {"kinect_eval": __version__, "python": platform.python_version()}
    for dist in ("numpy", "scipy", "pandas", "click", "matplotlib", "ezc3d", "pin"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def input_files(session: Session) -> list[Path]:
    files = [Path(session.manifest_path), Path(session.protocol_path)]
    for t in session.trials:
        files.append(Path(t.c3d))
        files += [Path(p) for p in t.recordings.values()]
    return files


def jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        if math.isnan(f):
            return None
        if math.isinf(f):  # JSON has no infinity; a window "to the end" is a real value
            return "inf" if f > 0 else "-inf"
        return f
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def run_summary(session: Session, trials: Sequence[TrialResult], opts: RunOptions,
             variants: Sequence[str]) -> dict[str, Any]:
    sensors = [{"id": s.id, "model": s.model, "placement_deg": s.placement_deg,
                "sdk_version": s.sdk_version} for s in session.sensors]
    per_trial = []
    for t in trials:
        per_trial.append({
            "trial": t.trial_id, "task": t.task, "mocap_frames": t.n_mocap_frames,
            "camera_frames": {c.sensor_id: c.n_frames for c in t.cameras},
            "time_offsets_s": {c.sensor_id: {"offset_s": c.offset_s, "source": c.offset_source,
                                             "quality": c.offset_quality,
                                             "trusted": c.offset_trusted, **c.offset_info}
                               for c in t.cameras},
            "calibration": t.calibration,
            "gated_joints": {f"{f.sensor_model}/{f.variant}": f.n_gated for f in t.fused},
            # mean NIS per measurement row and its 95 % chi-square interval, fused and per
            # sensor (FusionResult.nis_summary)
            "nis": {f"{f.sensor_model}/{f.variant}": f.nis for f in t.fused},
            "swaps": {f"{f.sensor_model}/{f.variant}": f.swaps for f in t.fused if f.swaps},
            "reference_notes": list(t.reference_notes),
        })
    return jsonable({
        "session": session.name, "trials": len(trials),
        "mocap_frames": int(sum(t.n_mocap_frames for t in trials)),
        "sensors": sensors, "frame": opts.frame, "variants": list(variants),
        "per_trial": per_trial,
    })


def clock_summary(trials: Sequence[TrialResult], on_untrusted: str) -> dict[str, Any]:
    """The run summary's ``clock_offsets``: the policy, the trust rule, and every offset the
    run did not take from the manifest or a synchronised group, with what it did with it."""

    rows = []
    for t in trials:
        for c in t.cameras:
            if c.offset_source in ("estimated", "not found"):
                rows.append({"trial": t.trial_id, "sensor": c.sensor_id,
                             "offset_s": c.offset_s, "trusted": c.offset_trusted,
                             "ci_s": c.offset_info.get("ci_s"),
                             "pooled": c.offset_info.get("pooled", ""),
                             "action": c.offset_info.get("action", "used")})
    untrusted = [r for r in rows if not r["trusted"]]
    return {
        "on_untrusted": on_untrusted,
        "trust_rule": {"max_ci_halfwidth_s": ta.TRUST_MAX_CI_HALFWIDTH_S,
                       "min_quality": ta.TRUST_MIN_QUALITY,
                       "min_peak_margin": ta.TRUST_MIN_PEAK_MARGIN,
                       "min_motion": ta.TRUST_MIN_MOTION},
        "estimated": len(rows), "untrusted": len(untrusted),
        "untrusted_offsets": untrusted,
        "text": (f"clock offsets: {len(rows)} estimated, {len(untrusted)} not trustworthy"
                 + (f" ({'used all the same' if on_untrusted == 'use' else 'run stopped'}; "
                    "raw clocks where none was found)" if untrusted else "")),
    }


def timings_block(timings: dict[str, Any], trials: Sequence[TrialResult]) -> dict[str, Any]:
    """run.json ``timings_s``: the run's own stages (wall seconds), the per-trial stages
    summed over trials (``stages``; compute seconds, in whichever process they ran) and
    ``per_trial``."""
    stages: dict[str, float] = {}
    for t in trials:
        for k, v in t.timings_s.items():
            stages[k] = stages.get(k, 0.0) + v
    return {**timings, "stages": stages,
            "per_trial": {t.trial_id: t.timings_s for t in trials}}


def timed(timings: dict[str, float], key: str, t0: float) -> float:
    now = time.perf_counter()
    timings[key] = timings.get(key, 0.0) + (now - t0)
    return now
