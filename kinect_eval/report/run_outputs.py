"""Writing a run's outputs: tables, figures, the PDF report, ``run.json``, fused skeletons.

:func:`write_run_outputs` fills a staging folder (``kinect_eval.io.atomic.staged_folder``, so
the output folder appears whole or not at all; the angle curves' files are written by a forked
child, :func:`in_background`, beside the report); :func:`write_fused` writes one fusion
variant's joint centres (CSV and C3D, mocap frame) and its joint angles
(:func:`fused_angles_csv`) as soon as a worker has them.
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from kinect_eval import __version__
from kinect_eval.errors import OutputError
from kinect_eval.evaluation.evaluate import (
    by_task,
    table4_by_task,
)
from kinect_eval.io.atomic import atomic_path
from kinect_eval.io.c3d import write_c3d
from kinect_eval.io.machine import own_peak_rss_mb
from kinect_eval.io.tables import write_joint_centres_csv
from kinect_eval.recordings import JointCentres
from kinect_eval.report.constraints import constraints_check
from kinect_eval.report.provenance import (
    input_files,
    jsonable,
    sha256_file,
    timed,
    timings_block,
    versions,
)
from kinect_eval.results import FusedEval, Progress, RunResult
from kinect_eval.session.manifest import Session

__all__ = ["MODEL_ANGLE_PREFIX", "fused_angles_csv", "in_background", "write_fused",
           "write_run_outputs"]


def write_run_outputs(result: RunResult, session: Session, stage: Path, timings: dict[str, Any],
                   t_start: float, progress: Progress | None) -> None:
    """Tables, figures, the PDF and run.json into the staging folder ``stage`` (the fused
    joint centres are already in ``stage/fused``)."""
    from kinect_eval.report import figures as report
    steps = ("csv", "figures", "pdf", "run.json")

    def step(k: int) -> None:
        if progress:
            progress("report", k, len(steps), steps[k - 1] if k else "")

    step(0)
    t = time.perf_counter()
    csv = {
        "table2_joint_errors.csv": result.table2,
        "table3_segment_lengths.csv": result.table3,
        "improvements.csv": result.improvements,
        "table2_by_trial.csv": result.table2_by_trial,
        "table3_by_trial.csv": result.table3_by_trial,
        "table2_by_task.csv": by_task(result.table2_by_trial, "joint"),
        "table3_by_task.csv": by_task(result.table3_by_trial, "segment"),
        "table4_joint_angles.csv": result.table4,
        "table4_by_trial.csv": result.table4_by_trial,
        "table4_by_task.csv": table4_by_task(result.table4_by_trial),
    }
    # the world frame beside the body frame, whatever --frame says; Table 3 (segment
    # lengths) does not depend on the frame, so it has no world copy
    if "world" in result.table2_by_frame:
        csv["table2_joint_errors_world.csv"] = result.table2_by_frame["world"]
    if result.improvements_world is not None:
        csv["improvements_world.csv"] = result.improvements_world
    for name, df in csv.items():
        df.to_csv(stage / name, index=False, float_format="%.3f")
    t = timed(timings, "write_tables", t)
    step(1)
    # The angle curves of each trial (the run's first variant fused) are drawn once, here;
    # a forked child writes their own files while this process draws the other figures and
    # the report, which prints the same figures (on a second core their files cost no wall
    # time: docs/run.md)
    (stage / "figures").mkdir(exist_ok=True)
    variant = _first_variant(result)
    angle_figs = [report.angle_curves_figure(tr, variant) for tr in result.trials]
    saved = in_background(report.save_angle_curves,
                          [(tr.trial_id, f) for tr, f in zip(result.trials, angle_figs,
                                                              strict=True)],
                          stage / "figures")
    t = timed(timings, "angle_figures", t)
    try:
        report.figure4_segment_lengths(result.lengths, stage / "figure4_segment_lengths.pdf",
                                       stage / "figure4_segment_lengths.png")
        report.joint_error_bars(result.table2, stage / "joint_errors.pdf",
                                stage / "joint_errors.png")
        t = timed(timings, "figures", t)
        step(2)
        vers = versions()
        report.write_report_pdf(
            stage / "report.pdf", table2=result.table2, table3=result.table3,
            improvements=result.improvements, figure_pngs=(), summary=result.summary,
            parameters=result.parameters, versions=vers, lengths=result.lengths,
            table4=result.table4, angle_figures=angle_figs,
            table2_by_frame=result.table2_by_frame,
        )
        t = timed(timings, "pdf", t)
    except BaseException:
        with contextlib.suppress(Exception):
            saved()  # the child's outcome, not to leave it behind
        raise
    saved()
    t = timed(timings, "angle_figures", t)  # waiting for the child, if it is still drawing
    step(3)
    inputs = {str(p): sha256_file(p) for p in input_files(session)}
    timings["checksums"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_start
    run = {
        "kinect_eval_version": __version__,
        "session_dir": str(Path(session.root).resolve()),
        "parameters": result.parameters,
        "inputs": inputs,
        "versions": vers,
        "constraints": constraints_check(),
        "timings_s": jsonable(timings_block(timings, result.trials)),
        # the main process's own peak (with --jobs 1 the whole run but the C3D writer's
        # short-lived forks); a wait4 peak of the command also counts those children
        "memory": {"peak_rss_mb": round(own_peak_rss_mb(), 1),
                   "scope": "this process's own pages since it started (VmHWM): worker "
                            "processes and the C3D writer's child processes not counted"},
        "summary": result.summary,
    }
    (stage / "run.json").write_text(json.dumps(jsonable(run), indent=2, sort_keys=True),
                                    encoding="utf-8")
    step(4)


def in_background(fn: Callable[..., None], *args: Any) -> Callable[[], None]:
    """Start ``fn(*args)`` in a forked child process (it sees this process's objects as they
    are now, copy-on-write) and return ``wait()``, which waits for it and re-raises its
    exception here. Where ``os.fork`` is missing, ``fn`` runs at once."""
    if not hasattr(os, "fork"):  # pragma: no cover - not on POSIX
        fn(*args)
        return lambda: None
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into the caller's code
        code = 0
        try:
            os.close(read_fd)
            try:
                fn(*args)
            except BaseException as exc:  # noqa: BLE001 - sent whole to the parent
                code = 1
                try:
                    msg = pickle.dumps(exc)
                except Exception:  # noqa: BLE001 - an exception that cannot be pickled
                    msg = pickle.dumps(RuntimeError(f"{type(exc).__name__}: {exc}"))
                with os.fdopen(write_fd, "wb") as fh:
                    fh.write(msg)
        finally:
            os._exit(code)
    os.close(write_fd)

    def wait() -> None:
        with os.fdopen(read_fd, "rb") as fh:
            msg = fh.read()
        _, status = os.waitpid(pid, 0)
        if msg:
            raise pickle.loads(msg)
        code = os.waitstatus_to_exitcode(status)
        if code != 0:
            raise OutputError(f"the process writing the figures failed (exit status {code})")

    return wait


def _first_variant(result: RunResult) -> str | None:
    """The run's first fusion variant (the default run's ``H``, the paper's), or None."""
    variants = (result.parameters.get("options") or {}).get("variants") or []
    return str(variants[0]) if variants else None


def write_fused(fused_dir: Path, trial_id: str, f: FusedEval) -> None:
    """One fused variant's files in ``fused_dir``: ``<stem>.csv`` and ``<stem>.c3d`` (joint
    centres, mocap frame) and ``<stem>_angles.csv`` (:func:`fused_angles_csv`, when the
    angles are there), ``stem = <trial>_<sensor_model>_<variant>``."""
    assert f.positions_mocap_m is not None
    stem = f"{trial_id}_{f.sensor_model}_{f.variant}"
    centres = JointCentres(names=f.names, time_s=f.time_s, positions_m=f.positions_mocap_m,
                           frame="mocap", source=f"fusion {f.variant}")
    write_joint_centres_csv(fused_dir / f"{stem}.csv", centres)
    _write_fused_c3d(write_c3d, fused_dir / f"{stem}.c3d", f)
    if f.angles_deg is not None:
        with atomic_path(fused_dir / f"{stem}_angles.csv") as tmp:
            tmp.write_text(fused_angles_csv(f), encoding="utf-8")


#: prefix of the filter state's angle columns in ``fused/<stem>_angles.csv`` (the model
#: names three of its coordinates as the joint-centre angles are named, e.g. knee_flexion_r)
MODEL_ANGLE_PREFIX = "model_"


def fused_angles_csv(f: FusedEval) -> str:
    """The text of ``fused/<stem>_angles.csv``: one row per fused frame, ``time_s`` (mocap
    clock, 6 decimals), the joint-centre angles of
    :data:`kinect_eval.evaluation.angles.ANGLES` measured on the fused joint centres in the
    mocap frame, then the filter state's joint angles as ``model_<model joint name>``
    (degrees, 4 decimals; empty where undefined)."""
    from kinect_eval.evaluation.angles import ANGLES

    assert f.angles_deg is not None
    n = int(np.asarray(f.time_s).shape[0])
    parts = [np.asarray(f.time_s, dtype=float).reshape(n, 1),
             np.asarray(f.angles_deg, dtype=float)]
    cols = ["time_s", *ANGLES]
    if f.model_angles_deg is not None:
        parts.append(np.asarray(f.model_angles_deg, dtype=float))
        cols += [MODEL_ANGLE_PREFIX + a for a in f.model_angle_names]
    values = np.concatenate(parts, axis=1)
    fmt = ["%.6f"] + ["%.4f"] * (values.shape[1] - 1)
    row = ",".join(fmt)
    lines = [",".join(cols)]
    finite = np.isfinite(values).all(axis=1)
    for i, r in enumerate(values.tolist()):
        if finite[i]:
            lines.append(row % tuple(r))
        else:
            lines.append(",".join("" if v != v else f % v for f, v in zip(fmt, r, strict=True)))
    return "\n".join(lines) + "\n"


def _write_fused_c3d(write_c3d: Any, path: Path, f: FusedEval) -> None:
    """Fused joint centres as a C3D (mm, mocap frame) on a uniform grid at the fused rate."""
    if f.time_s.size < 2:
        return
    dt = float(np.median(np.diff(f.time_s)))
    rate = 1.0 / dt
    first = int(round(f.time_s[0] * rate)) + 1
    write_c3d(path, list(f.names), f.positions_mocap_m, rate, first_frame=max(first, 1))
