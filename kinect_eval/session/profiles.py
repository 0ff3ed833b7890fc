"""Stress profiles: data files of overrides merged into a simulation protocol.

A profile (``protocols/stress/<name>.toml``, or any path) holds ``name``, ``description``,
``breaks`` (which assumption of the current fusion settings it breaks) and an ``[override]``
table that is deep-merged into the protocol's table: a scalar or a list replaces the
protocol's value, a table is merged key by key, an array of tables (``[[override.sensors]]``)
replaces the protocol's whole array. Every key of the override must exist in the protocol,
except the optional sensor-model keys (:data:`OPTIONAL_MODEL_KEYS`, among them the second error
model's ``error_model`` and ``literature`` table, whose keys its own parser checks), the sensor
ids of a ``literature.camera_quality`` table and ``cameras.reference_distance_m``, so a misspelt
key is an error, not a silent no-op.

:func:`kinect_eval.io.toml_out.dumps_toml` writes a merged protocol back as TOML (the session
writer puts it beside a profile's session as ``protocol.toml``, so ``kinect-eval run`` reads the
same ``[fusion]`` and placements the simulation used). Pure: no file is read or written here.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from kinect_eval.errors import ManifestError

__all__ = ["OPTIONAL_CAMERA_KEYS", "OPTIONAL_MODEL_KEYS", "PROFILE_KEYS", "apply_profile",
]

#: sensor-model keys a protocol may omit (defaults: off); see docs/simulation.md
OPTIONAL_MODEL_KEYS = frozenset({
    "bias_frame", "pelvis_error_mm", "swap_rate_per_min", "swap_duration_s",
    "swap_min_view_deg", "swap_leg_fraction", "loss_burst_rate_per_min", "loss_burst_s",
    "fov_deg", "error_model", "literature",
    "clock_offset_range_s",
})
OPTIONAL_CAMERA_KEYS = frozenset({"reference_distance_m"})
PROFILE_KEYS = frozenset({"name", "description", "breaks", "override"})


def _merge(base: dict[str, Any], over: Mapping[str, Any], where: str, path: str) -> None:
    for k, v in over.items():
        here = f"{where}.{k}" if where else k
        parent = where.split(".")[0] if where else ""
        allowed_new = ((parent == "sensor_models" and where.count(".") == 1
                        and k in OPTIONAL_MODEL_KEYS)
                       or (where == "cameras" and k in OPTIONAL_CAMERA_KEYS)
                       # the literature model's per-camera quality names sensors, not keys
                       or (parent == "sensor_models" and where.count(".") == 3
                           and where.endswith(".literature.camera_quality")))
        if k not in base and not allowed_new:
            raise ManifestError(f"{path}: [override] key {here!r} is not in the protocol")
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _merge(base[k], v, here, path)
        else:
            base[k] = copy.deepcopy(v)


def apply_profile(protocol: Mapping[str, Any], profile: Mapping[str, Any]) -> dict[str, Any]:
    """A new protocol table: ``protocol`` with ``profile["override"]`` merged in and a
    ``[profile]`` table recording which profile it is."""
    out = copy.deepcopy(dict(protocol))
    _merge(out, profile["override"], "", str(profile.get("_path", profile.get("name"))))
    out["profile"] = {"name": str(profile["name"]),
                      "description": str(profile.get("description", "")),
                      "breaks": str(profile.get("breaks", ""))}
    return out
