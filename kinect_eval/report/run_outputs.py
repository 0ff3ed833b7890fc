"""Writing a run's outputs: tables, figures, the PDF report, ``run.json``, fused skeletons.

:func:`write_run_outputs` fills a staging folder (``kinect_eval.io.atomic.staged_folder``, so
the output folder appears whole or not at all); :func:`write_fused` writes one fusion
variant's joint centres (CSV and C3D, mocap frame) as soon as a worker has them.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from kinect_eval import __version__
from kinect_eval.evaluation.evaluate import (
    by_task,
)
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

__all__ = ["write_fused", "write_run_outputs"]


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
    figs = []
    report.figure4_segment_lengths(result.lengths, stage / "figure4_segment_lengths.pdf",
                                   stage / "figure4_segment_lengths.png")
    figs.append(stage / "figure4_segment_lengths.png")
    report.joint_error_bars(result.table2, stage / "joint_errors.pdf",
                            stage / "joint_errors.png")
    figs.append(stage / "joint_errors.png")
    t = timed(timings, "figures", t)
    step(2)

    vers = versions()
    report.write_report_pdf(
        stage / "report.pdf", table2=result.table2, table3=result.table3,
        improvements=result.improvements, figure_pngs=(), summary=result.summary,
        parameters=result.parameters, versions=vers, lengths=result.lengths,
        table2_by_frame=result.table2_by_frame,
    )
    t = timed(timings, "pdf", t)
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


def write_fused(fused_dir: Path, trial_id: str, f: FusedEval) -> None:

    assert f.positions_mocap_m is not None
    stem = f"{trial_id}_{f.sensor_model}_{f.variant}"
    centres = JointCentres(names=f.names, time_s=f.time_s, positions_m=f.positions_mocap_m,
                           frame="mocap", source=f"fusion {f.variant}")
    write_joint_centres_csv(fused_dir / f"{stem}.csv", centres)
    _write_fused_c3d(write_c3d, fused_dir / f"{stem}.c3d", f)


def _write_fused_c3d(write_c3d: Any, path: Path, f: FusedEval) -> None:
    """Fused joint centres as a C3D (mm, mocap frame) on a uniform grid at the fused rate."""
    if f.time_s.size < 2:
        return
    dt = float(np.median(np.diff(f.time_s)))
    rate = 1.0 / dt
    first = int(round(f.time_s[0] * rate)) + 1
    write_c3d(path, list(f.names), f.positions_mocap_m, rate, first_frame=max(first, 1))
