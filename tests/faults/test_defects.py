"""Two defects of ``--out``, each fixed: a folder name too long for the file system ended in
a traceback (``OSError: [Errno 36] File name too long``); a link to a non-empty folder was
refused naming the link's target instead of the path typed."""

from __future__ import annotations

import pytest
from faultkit import SMALL, beside, one_line, run

pytestmark = pytest.mark.faults


@pytest.mark.parametrize("command", ["run", "simulate", "cohort"])
def test_a_300_character_folder_name_is_one_line(session_dir, cohort_dir, work, command):
    base = work / f"long-name-{command}"
    out = base / ("r" * 300)
    args = {"run": ["run", str(session_dir), "--out", str(out), "--quiet"],
            "simulate": ["simulate", str(out), *SMALL],
            "cohort": ["cohort", str(cohort_dir), "--out", str(out), "--quiet"]}[command]
    p = run(args, base / "logs")
    assert p.popen.returncode == 1
    assert one_line(p.stderr) == f"error: {out}: cannot be an output folder: File name too long"


@pytest.mark.parametrize("command", ["run", "simulate"])
def test_a_link_to_a_non_empty_folder_is_named_as_typed(session_dir, work, command):
    base = work / f"link-{command}"
    target = base / "full"
    target.mkdir(parents=True)
    (target / "keep.txt").write_text("mine")
    link = base / "link"
    link.symlink_to(target)
    args = {"run": ["run", str(session_dir), "--out", str(link), "--quiet"],
            "simulate": ["simulate", str(link), *SMALL]}[command]
    p = run(args, base / "logs")
    assert p.popen.returncode == 1
    assert one_line(p.stderr) == (f"error: {link} (a link to {target}): folder exists and is "
                                  "not empty (use --force to replace its contents)")
    assert (target / "keep.txt").read_text() == "mine" and link.is_symlink()
    assert beside(link) == [] and beside(target) == []
