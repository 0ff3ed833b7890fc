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


# --------------------------------------------------------------------------- faults
import errno  # noqa: E402
import signal  # noqa: E402
import time  # noqa: E402

from kinect_eval.errors import OutputBusy, OutputWriteError  # noqa: E402
from kinect_eval.io import atomic  # noqa: E402
from kinect_eval.io.atomic import (  # noqa: E402
    output_lock,
    prepare_output_dir,
    remove_leftovers,
    staged_folder,
    write_bytes,
)


def _in_child(fn) -> int:
    """``fn()`` in a forked child; its exit code (0: fn returned, 1: it raised)."""
    pid = os.fork()
    if pid == 0:
        code = 0
        try:
            fn()
        except BaseException:  # noqa: BLE001 - reported as the exit code
            code = 1
        os._exit(code)
    return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])


def _holder(out, ready_w, hold_s):
    """A child holding ``out``'s lock: says so on ``ready_w``, holds ``hold_s``, exits."""
    pid = os.fork()
    if pid == 0:
        try:
            with output_lock(out):
                os.write(ready_w, b"1")
                time.sleep(hold_s)
        finally:
            os._exit(0)
    return pid


def test_a_second_process_is_refused_naming_the_holder_then_may_wait(tmp_path):
    out = tmp_path / "out"
    r, w = os.pipe()
    pid = _holder(out, w, 1.5)
    assert os.read(r, 1) == b"1"
    info = __import__("json").loads((tmp_path / ".out.lock").read_text())
    assert info["pid"] == pid
    with pytest.raises(OutputBusy, match=f"pid {pid} on ") as ei:
        with output_lock(out):
            pass
    assert str(out) in str(ei.value) and "--wait" in str(ei.value)
    said = []
    t0 = time.monotonic()
    with output_lock(out, wait=True, on_wait=said.append):
        assert time.monotonic() - t0 > 0.5  # it waited for the holder to finish
        assert (tmp_path / ".out.lock").exists()
    os.waitpid(pid, 0)
    assert len(said) == 1 and f"pid {pid}" in said[0]
    assert not (tmp_path / ".out.lock").exists()  # removed on release


def test_a_killed_holder_does_not_block(tmp_path):
    out = tmp_path / "out"
    r, w = os.pipe()
    pid = _holder(out, w, 60)
    assert os.read(r, 1) == b"1"
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    assert (tmp_path / ".out.lock").exists()  # stale: its holder is dead
    t0 = time.monotonic()
    with output_lock(out):
        assert time.monotonic() - t0 < 1.0


def test_the_lock_is_reentrant_and_not_inherited_by_children(tmp_path):
    out = tmp_path / "out"
    with output_lock(out), output_lock(out), staged_folder(out) as stage:  # re-entrant
        (stage / "a.txt").write_text("a")

        def child_takes_it():
            with output_lock(out):
                pass

        assert _in_child(child_takes_it) == 1  # a forked child does not hold it: refused
    assert (out / "a.txt").read_text() == "a"
    assert sorted(os.listdir(tmp_path)) == ["out"]


def test_an_existing_folder_is_swapped_whole(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with staged_folder(out) as stage:
        (stage / "new.txt").write_text("new")
        assert sorted(os.listdir(out)) == ["old.txt"]  # untouched until the end
    assert sorted(os.listdir(out)) == ["new.txt"]
    assert sorted(os.listdir(tmp_path)) == ["out"]


def test_two_renames_where_no_exchange_and_a_cut_pair_is_put_back(tmp_path, monkeypatch):
    monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)
    out = tmp_path / "out"
    out.mkdir()
    (out / "v.txt").write_text("1")
    with staged_folder(out) as stage:
        (stage / "v.txt").write_text("2")
    assert (out / "v.txt").read_text() == "2" and sorted(os.listdir(tmp_path)) == ["out"]

    def killed_between_the_renames():
        os.environ[atomic.FAULT_PAUSE_ENV] = "aside"
        with staged_folder(out) as stage:
            (stage / "v.txt").write_text("3")

    pid = os.fork()
    if pid == 0:
        try:
            killed_between_the_renames()
        finally:
            os._exit(0)
    while open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] not in "Tt":
        time.sleep(0.01)
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    assert not out.exists()  # cut between "out aside" and "stage onto out"
    assert any(n.startswith(".out.old-") for n in os.listdir(tmp_path))
    with output_lock(out):  # the next holder puts the old folder back, removes the rest
        pass
    assert (out / "v.txt").read_text() == "2" and sorted(os.listdir(tmp_path)) == ["out"]


def test_leftovers_of_other_outputs_are_not_touched(tmp_path):
    out = tmp_path / "r"
    for name in (".r.stage-abcdefgh", ".r.x.stage-abcdefgh", ".r.old-abcdefgh",
                 ".rr.stage-abcdefgh"):
        (tmp_path / name).mkdir()
    (tmp_path / ".r.abcdefgh.tmp").write_text("x")
    (tmp_path / ".r.partial").mkdir()
    removed = remove_leftovers(out)
    assert sorted(p.name for p in removed) == [".r.abcdefgh.tmp", ".r.old-abcdefgh",
                                               ".r.stage-abcdefgh"]
    assert out.is_dir()  # .r.old-* was put back: there was no r
    assert sorted(os.listdir(tmp_path)) == [".r.partial", ".r.x.stage-abcdefgh",
                                            ".rr.stage-abcdefgh", "r"]


def test_no_room_names_the_output_and_leaves_nothing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(OutputWriteError) as ei, staged_folder(out) as stage:
        (stage / "sub").mkdir()
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(stage / "sub" / "x.csv"))
    assert str(ei.value) == (f"{out}: cannot write the output: No space left on device "
                             "(writing sub/x.csv); nothing was written there")
    assert os.listdir(tmp_path) == []
    with pytest.raises(OutputWriteError, match="one.txt: cannot write the output: Disk quota"):
        with atomic.atomic_path(tmp_path / "one.txt"):
            raise OSError(errno.EDQUOT, os.strerror(errno.EDQUOT))
    assert os.listdir(tmp_path) == []


def test_a_file_stopped_at_the_size_limit_is_refused(tmp_path):
    """A writer that ignores its write errors (as ezc3d does) leaves a file cut at the
    file-size limit: refused, not renamed into place."""
    import resource

    target = tmp_path / "cut.bin"

    def careless_writer_under_a_limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
        try:
            with atomic.atomic_path(target) as tmp:
                with open(tmp, "wb") as fh:
                    try:
                        fh.write(b"x" * 10000)
                        fh.flush()
                    except OSError:
                        pass  # the careless part
        except OutputWriteError as exc:
            assert "File too large" in str(exc)
            raise

    assert _in_child(careless_writer_under_a_limit) == 1
    assert os.listdir(tmp_path) == []
    write_bytes(target, b"y" * 10000)  # without a limit: written
    assert target.stat().st_size == 10000


def test_prepare_output_dir_names_the_path_as_given(tmp_path):
    long_name = tmp_path / ("r" * 300)
    with pytest.raises(OutputError) as ei:
        prepare_output_dir(long_name)
    assert str(ei.value) == f"{long_name}: cannot be an output folder: File name too long"
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep").write_text("k")
    link = tmp_path / "link"
    link.symlink_to(full)
    with pytest.raises(OutputError) as ei:
        prepare_output_dir(link)
    assert str(ei.value).startswith(f"{link} (a link to {full}): folder exists and is not "
                                    "empty")
    assert prepare_output_dir(link, force=True) == full
    with pytest.raises(OutputError, match="must not contain or be inside"):
        prepare_output_dir(full / "results", inputs=[full])
