import os
import stat

import pytest

from kinect_eval.io.atomic import atomic_path, write_text


def test_written_whole_with_normal_permissions(tmp_path):
    target = tmp_path / "sub" / "out.txt"
    write_text(target, "hello\n")
    assert target.read_text() == "hello\n"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask


def test_failure_leaves_nothing(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("new, half written")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


# --------------------------------------------------------------------------- output folders
from kinect_eval.errors import OutputError  # noqa: E402
from kinect_eval.io.atomic import check_output_location, resolve_output_dir  # noqa: E402


def _listing(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@pytest.mark.parametrize("make", ["parent_is_file", "name_too_long", "sys", "proc",
                                  "read_only"])
def test_bad_output_location_is_one_line_and_leaves_nothing(tmp_path, make):
    if make == "parent_is_file":
        (tmp_path / "f").write_text("x")
        out = tmp_path / "f" / "results"
    elif make == "name_too_long":
        out = tmp_path / ("r" * 250)
    elif make == "sys":
        out = __import__("pathlib").Path("/sys/kinect-eval-results")
    elif make == "proc":
        out = __import__("pathlib").Path("/proc/kinect-eval-results")
    else:
        if os.geteuid() == 0:
            pytest.skip("root writes into read-only folders")
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        out = ro / "results"
    before = _listing(tmp_path)
    try:
        with pytest.raises(OutputError) as ei:
            check_output_location(out)
    finally:
        if make == "read_only":
            (tmp_path / "ro").chmod(0o700)
    msg = str(ei.value)
    assert str(out) in msg and "\n" not in msg
    assert _listing(tmp_path) == before


def test_good_location_leaves_nothing(tmp_path):
    out = tmp_path / "a" / "b" / "results"
    check_output_location(out)
    assert list(tmp_path.iterdir()) == []


def test_symlink_to_empty_folder_is_its_target(tmp_path):
    target = tmp_path / "real"
    target.mkdir()
    link = tmp_path / "link"
    link.symlink_to(target)
    assert resolve_output_dir(link) == target.resolve()
    check_output_location(resolve_output_dir(link))
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "nowhere")
    with pytest.raises(OutputError, match="does not exist"):
        resolve_output_dir(dangling)
    assert resolve_output_dir(tmp_path / "plain") == tmp_path / "plain"
