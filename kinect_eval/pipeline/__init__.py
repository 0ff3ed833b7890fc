"""Orchestration: a session run (:mod:`.run`, re-exported here:
``kinect_eval.pipeline.run_session``),
one trial's stages (:mod:`.trial`), the robustness matrix and the multi-seed summary
(:mod:`.robustness`), cohorts (:mod:`.cohort`). The top layer: it calls every stage below
and the report writers.
"""

from __future__ import annotations

from kinect_eval.pipeline.run import (
    BLAS_ENV_VARS,
    MEMORY_BASE_MB,
    MEMORY_MB_PER_RECORDED_S,
    CameraEval,
    FusedEval,
    Progress,
    RunOptions,
    RunResult,
    TrialResult,
    blas_threads,
    check_session,
    default_jobs,
    estimate_memory_mb,
    run_session,
    worker_init,
)

__all__ = [
    "BLAS_ENV_VARS",
    "MEMORY_BASE_MB",
    "MEMORY_MB_PER_RECORDED_S",
    "CameraEval",
    "FusedEval",
    "Progress",
    "RunOptions",
    "RunResult",
    "TrialResult",
    "blas_threads",
    "check_session",
    "default_jobs",
    "estimate_memory_mb",
    "run_session",
    "worker_init",
]
