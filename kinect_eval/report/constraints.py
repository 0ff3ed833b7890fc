"""The versions the tests ran with (``constraints.txt`` at the project root, used by
``make install``), compared with what is installed, for ``run.json``.

``constraints.txt`` holds ``name==version`` lines (``pip freeze`` of the test environment minus
the project itself); ``#`` comments and blank lines are ignored.
"""

from __future__ import annotations

import re
from importlib import metadata
from pathlib import Path

__all__ = ["CONSTRAINTS_FILE", "constraints_check", "read_constraints"]

#: Where ``make install`` reads the pins: the project root (beside ``pyproject.toml``).
CONSTRAINTS_FILE = Path(__file__).resolve().parents[2] / "constraints.txt"

_PIN = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*==\s*([^\s;#]+)")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def read_constraints(path: str | Path) -> dict[str, str]:
    """``{normalised name: pinned version}`` of a constraints file (``name==version`` lines)."""
    out: dict[str, str] = {}
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        m = _PIN.match(line)
        if m:
            out[_norm(m.group(1))] = m.group(2)
    return out


def constraints_check(path: str | Path | None = None) -> dict[str, object]:
    """Whether the installed versions match the pins.

    Returns ``{"file": str | None, "match": bool | None, "checked": int, "mismatches":
    {name: {"pinned": v, "installed": v or "not installed"}}}``; ``file`` and ``match`` are
    None when there is no constraints file (an install from a wheel).
    """
    p = Path(path) if path is not None else CONSTRAINTS_FILE
    if not p.is_file():
        return {"file": None, "match": None, "checked": 0, "mismatches": {}}
    pins = read_constraints(p)
    mism: dict[str, dict[str, str]] = {}
    for name, want in sorted(pins.items()):
        try:
            have = metadata.version(name)
        except metadata.PackageNotFoundError:
            have = "not installed"
        if have != want:
            mism[name] = {"pinned": want, "installed": have}
    return {"file": str(p), "match": not mism, "checked": len(pins), "mismatches": mism}
