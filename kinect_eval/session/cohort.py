"""A cohort as data: the sessions of many subjects and their covariates (``cohort.toml``, read
and written by :mod:`kinect_eval.session.cohort_file`; docs/cohort.md)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["COVARIATES", "Cohort", "CohortSession"]

#: per-subject covariates a cohort manifest may carry, and their types
COVARIATES: dict[str, type] = {"height_m": float, "sex": str, "age_years": float, "group": str}


@dataclass(frozen=True)
class CohortSession:
    """One subject's session: its id, folder (absolute) and covariates."""

    subject: str
    path: Path
    covariates: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Cohort:
    """A parsed ``cohort.toml``: the sessions (sorted by subject) and the statistics' settings
    (bootstrap seed, resamples and confidence level)."""

    name: str
    path: Path
    sessions: tuple[CohortSession, ...]
    seed: int = 0
    n_bootstrap: int = 2000
    confidence: float = 0.95


