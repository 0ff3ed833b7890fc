"""Reading protocol files and stress profiles (``protocols/*.toml``, ``protocols/stress/``).

:func:`load_protocol` is the one place a protocol file is read for a run: it returns the frozen
:class:`kinect_eval.session.protocol.Protocol` that ``run``, ``validate``, ``fuse`` and
``robustness`` pass down. :func:`read_protocol_table` gives the parsed table itself (with a
stress profile merged in), from which the simulator reads its own sections.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from kinect_eval.errors import ManifestError
from kinect_eval.io.resources import data_dir, read_toml, resolve_data_file
from kinect_eval.session.profiles import PROFILE_KEYS, apply_profile
from kinect_eval.session.protocol import Protocol, protocol_from_table

__all__ = ["known_profiles", "load_profile", "load_protocol", "profiles_dir",
           "read_protocol_table"]


def profiles_dir() -> Path:
    """The folder of the shipped stress profiles (``protocols/stress``)."""
    return data_dir() / "stress"


def known_profiles() -> list[str]:
    """Names of the shipped stress profiles (``protocols/stress/*.toml``), sorted."""
    return sorted(p.stem for p in profiles_dir().glob("*.toml"))


def load_profile(name_or_path: str | Path) -> dict[str, Any]:
    """A stress profile's table by shipped name or path; unknown names list the shipped ones."""
    p = Path(name_or_path)
    if not (p.suffix and p.exists()):
        cand = profiles_dir() / f"{name_or_path}.toml"
        if not cand.exists():
            raise ManifestError(f"unknown stress profile {str(name_or_path)!r}: not a file, "
                                f"and not one of the shipped ones ({', '.join(known_profiles())})")
        p = cand
    d = read_toml(p)
    bad = sorted(set(d) - PROFILE_KEYS)
    if bad:
        raise ManifestError(f"{p}: unknown key(s) {', '.join(bad)} (a profile holds "
                            f"{', '.join(sorted(PROFILE_KEYS))})")
    if not isinstance(d.get("override"), dict):
        raise ManifestError(f"{p}: missing table [override]")
    d.setdefault("name", p.stem)
    d["_path"] = str(p)
    return d


def read_protocol_table(name_or_path: str | Path, profile: str | Path | None = None
                        ) -> tuple[Path, dict[str, Any]]:
    """A protocol file's path and its parsed table, by shipped name (``"colombel2020"``) or
    path, with a stress profile's overrides merged in (``profile``: a name under
    ``protocols/stress/`` or a path; :func:`kinect_eval.session.profiles.apply_profile`)."""
    path = resolve_data_file("", name_or_path)
    d = read_toml(path)
    if profile is not None:
        d = apply_profile(d, load_profile(profile))
    return path, d


def load_protocol(name_or_path: str | Path, profile: str | Path | None = None) -> Protocol:
    """The checked :class:`~kinect_eval.session.protocol.Protocol` of a protocol file (by shipped
    name or path, ``profile`` merged in). Errors name the file and the key."""
    path, d = read_protocol_table(name_or_path, profile)
    return protocol_from_table(path, d)


