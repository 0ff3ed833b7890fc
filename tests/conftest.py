"""Shared fixtures. Real recordings from other labs live outside the project in
``../shared/data/real`` (never committed); tests that need them skip when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

PROJECT = Path(__file__).resolve().parents[1]
REAL_DATA = Path(os.environ.get("KINECT_EVAL_REAL_DATA")  # a worktree elsewhere can point here
                 or (PROJECT / ".." / "shared" / "data" / "real")).resolve()


@pytest.fixture
def real_data() -> Path:
    """The folder of real files; skips the test when it is absent."""
    if not REAL_DATA.is_dir():
        pytest.skip(f"real data folder {REAL_DATA} is absent (it is not part of the project)")
    return REAL_DATA


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(12345)


#: A fusion configuration whose R is the same for every joint (no smaller pelvis R, no
#: state-blind pelvis) and whose noise levels are those the engine tests' synthetic streams
#: are drawn with (R from these constants: ``noise = "protocol"``). The shipped protocol's
#: settings (FusionConfig's defaults) assume a real camera's error pattern (pelvis tracked
#: best); these tests generate uniform noise.
UNIFORM_FUSION = {
    "sigma_tracked_m": 0.05, "sigma_inferred_m": 0.15, "q_angle_rad_per_sqrt_s": 0.5,
    "q_root_m_per_sqrt_s": 0.15, "delta_max_s": 0.040, "joint_sigma_scale": {},
    "state_blind_joints": [], "length_init": "fused", "length_noise_scale": {},
    "length_measurements": [], "noise": "protocol",
}


@pytest.fixture
def uniform():
    """``uniform(**overrides) -> FusionConfig``: :data:`UNIFORM_FUSION` with ``[fusion]``
    keys overridden (parsed by ``FusionConfig.from_mapping``, as a protocol's would be)."""
    from kinect_eval.fusion.engine import FusionConfig

    def make(**over):
        return FusionConfig.from_mapping({**UNIFORM_FUSION, **over})

    return make
