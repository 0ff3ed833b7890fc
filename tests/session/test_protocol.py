"""The one Protocol object: read once, checked, and the engine's defaults equal the shipped one."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from kinect_eval.errors import InputFileError
from kinect_eval.fusion.engine import FusionConfig
from kinect_eval.session.protocol import protocol_from_table
from kinect_eval.session.protocol_file import load_protocol, read_protocol_table

SHIPPED = Path(__file__).resolve().parents[2] / "protocols" / "colombel2020.toml"


def test_fusion_config_defaults_are_the_shipped_protocol_s() -> None:
    """`fuse` without --protocol and `run` run the same filter."""
    assert FusionConfig() == load_protocol("colombel2020").fusion


def test_the_protocol_carries_what_the_file_says() -> None:
    raw = tomllib.loads(SHIPPED.read_text(encoding="utf-8"))  # read here, not by the code
    p = load_protocol("colombel2020")
    assert p.path == SHIPPED
    assert p.tasks == tuple(t["name"] for t in raw["tasks"])
    assert p.max_offset_s == raw["alignment"]["max_offset_s"]
    assert p.tuning_seeds == tuple(raw["fusion"]["tuning"]["seeds"])
    assert p.best_variant == raw["fusion"]["tuning"]["best_variant"]
    assert p.fusion.sigma_tracked_m == raw["fusion"]["sigma_tracked_m"]
    assert p.fusion.delta_max_s == raw["fusion"]["delta_max_s"]
    assert p.fusion.state_blind_joints == tuple(raw["fusion"]["state_blind_joints"])
    assert dict(p.fusion.joint_sigma_scale) == raw["fusion"]["joint_sigma_scale"]
    # a stress profile's overrides reach the run's protocol too
    q = load_protocol("colombel2020", "placements_45")
    assert q.fusion.placements_deg == (-45.0, 45.0)


def _table(**over: object) -> dict[str, object]:
    _, d = read_protocol_table("colombel2020")
    d = dict(d)
    d.update(over)
    return d


@pytest.mark.parametrize(("over", "message"), [
    ({"tasks": []}, "defines no tasks"),
    ({"tasks": [{"name": ""}]}, r"tasks\[0\].name"),
    ({"alignment": {"max_offset_s": 1.0, "window": 2}}, "may only hold"),
    ({"alignment": {"max_offset_s": -1}}, "max_offset_s must be a positive"),
    ({"alignment": {"on_untrusted": "maybe"}}, "on_untrusted must be one of use, stop"),
    ({"fusion": {"sigma_trackd_m": 0.03}}, "unknown key 'sigma_trackd_m'"),
    ({"fusion": {"sigma_tracked_m": -0.03}}, "sigma_tracked_m must be a positive"),
    ({"fusion": {"tuning": {"seeds": ["zero"]}}}, "seeds must be a list of integers"),
])
def test_a_bad_protocol_is_one_error_naming_the_file_and_key(over: dict[str, object],
                                                              message: str) -> None:
    path = Path("/lab/protocols/mine.toml")
    with pytest.raises(InputFileError, match=message) as info:
        protocol_from_table(path, _table(**over))
    assert str(info.value).startswith(f"{path}: ")


def test_a_missing_protocol_file_is_an_error_naming_it(tmp_path: Path) -> None:
    from kinect_eval.errors import KinectEvalError

    with pytest.raises(KinectEvalError, match="nope.toml"):
        load_protocol(tmp_path / "nope.toml")
