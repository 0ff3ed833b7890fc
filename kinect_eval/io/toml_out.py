"""TOML text out: the one writer behind session manifests and merged protocols.

:func:`toml_value` writes a scalar, list or inline table; :func:`toml_key` a bare or quoted
key; :func:`dumps_toml` a whole document (``[table]`` sections, ``[[array]]`` tables).
Strings are written as JSON strings, which are valid TOML basic strings; an infinite float as
TOML's ``inf`` / ``-inf`` (a window "to the end of the trial", ``[fusion]
length_init_window_s``). NaN (always a missing value that should not reach a document) and
values TOML cannot hold (an object) raise :class:`~kinect_eval.errors.ManifestError` naming
where.
Pure: returns text; :func:`kinect_eval.io.atomic.write_text` writes it.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from pathlib import Path, PurePosixPath
from typing import Any

from kinect_eval.errors import ManifestError

__all__ = ["dumps_toml", "toml_key", "toml_value"]

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def toml_key(k: str) -> str:
    """``k`` as a TOML key: bare when it may be, else quoted."""
    return k if _BARE_KEY.match(k) else json.dumps(k, ensure_ascii=False)


def toml_value(v: Any, where: str = "value") -> str:
    """A TOML value: booleans, integers, floats (not NaN), strings and paths (POSIX), lists
    and (inline) tables of them."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            raise ManifestError(f"{where}: cannot write a non-finite number ({v})")
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str | PurePosixPath | Path):
        text = v.as_posix() if isinstance(v, PurePosixPath | Path) else v
        return json.dumps(text, ensure_ascii=False)
    if isinstance(v, Mapping):
        inner = ", ".join(f"{toml_key(str(k))} = {toml_value(x, f'{where}.{k}')}"
                          for k, x in v.items())
        return "{ " + inner + " }" if inner else "{}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x, f"{where}[]") for x in v) + "]"
    raise ManifestError(f"{where}: cannot write a {type(v).__name__} to TOML")


def dumps_toml(d: Mapping[str, Any]) -> str:
    """TOML text of a document: scalars and lists first, then each sub-table as a ``[a.b]``
    section and each array of tables as ``[[a.b]]`` sections, recursively."""
    lines: list[str] = []

    def table(t: Mapping[str, Any], prefix: str) -> None:
        subs, arrays = [], []
        for k, v in t.items():
            if isinstance(v, dict):
                subs.append((k, v))
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                arrays.append((k, v))
            else:
                lines.append(f"{toml_key(k)} = {toml_value(v, f'{prefix}.{k}' if prefix else k)}")
        for k, v in subs:
            name = f"{prefix}.{toml_key(k)}" if prefix else toml_key(k)
            lines.append("")
            lines.append(f"[{name}]")
            table(v, name)
        for k, items in arrays:
            name = f"{prefix}.{toml_key(k)}" if prefix else toml_key(k)
            for item in items:
                lines.append("")
                lines.append(f"[[{name}]]")
                table(item, name)

    table(d, "")
    return "\n".join(lines).lstrip("\n") + "\n"
