"""Run a command in a private mount namespace (``unshare --mount``) with a small file system
or a read-only folder, and report what it left there (the faults tier's disk tests).

    unshare --mount --propagation private -- python nsrun.py RESULT.json \
        [--tmpfs DIR SIZE] [--ro DIR] -- COMMAND...

``--tmpfs DIR SIZE``: a tmpfs of SIZE (``mount -o size=``) on DIR, gone with the namespace;
``--ro DIR``: DIR bind-mounted read-only on itself (a write there fails with EROFS: checked
first). RESULT.json: ``{"rc", "listing" (every path under each tmpfs DIR), "ro_write"
(the errno name of a probe write in each read-only DIR)}``. The command's output goes to
this process's stdout/stderr.
"""

from __future__ import annotations

import errno
import json
import subprocess
import sys
from pathlib import Path

__all__ = ["main"]


def main(argv: list[str]) -> int:
    result = Path(argv[0])
    i = argv.index("--")
    opts, cmd = argv[1:i], argv[i + 1:]
    tmpfs: list[Path] = []
    ro: list[Path] = []
    k = 0
    while k < len(opts):
        if opts[k] == "--tmpfs":
            d = Path(opts[k + 1])
            d.mkdir(parents=True, exist_ok=True)
            subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={opts[k + 2]}", "tmpfs",
                            str(d)], check=True)
            tmpfs.append(d)
            k += 3
        elif opts[k] == "--ro":
            d = Path(opts[k + 1])
            subprocess.run(["mount", "--bind", str(d), str(d)], check=True)
            subprocess.run(["mount", "-o", "remount,bind,ro", str(d)], check=True)
            ro.append(d)
            k += 2
        else:
            raise SystemExit(f"nsrun: unknown option {opts[k]}")
    probes = {}
    for d in ro:
        try:
            (d / ".nsrun-probe").write_text("x")
            probes[str(d)] = "written"
        except OSError as exc:
            probes[str(d)] = errno.errorcode.get(exc.errno or 0, str(exc.errno))
    rc = subprocess.run(cmd, stdin=subprocess.DEVNULL).returncode
    listing = {str(d): sorted(str(p.relative_to(d)) for p in d.rglob("*")) for d in tmpfs}
    result.write_text(json.dumps({"rc": rc, "listing": listing, "ro_write": probes}),
                      encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
