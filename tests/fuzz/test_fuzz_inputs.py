"""Fuzz suite: generated malformed and valid-but-unusual inputs through the CLI.

Deterministic (hypothesis ``derandomize=True``, no example database). For every case:
no traceback (any exception but the CLI's own handling fails the test), a non-zero exit with
one ``error:`` message naming the file (or the manifest key / output folder), nothing written
beside the inputs, inputs byte-identical afterwards. When a mutated file still loads, the
numbers are checked against the file's own bytes, decoded here independently of the loaders.

Cases: C3D 80, Kinect 2 CSV 60, Azure CSV 50, Azure JSON 60, manifest 40, output folder 20.
"""

from __future__ import annotations

import atexit
import contextlib
import csv
import hashlib
import importlib.util
import io
import json
import shutil
import struct
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from kinect_eval.cli.main import main  # noqa: E402
from kinect_eval.io.azure import write_azure_csv, write_azure_json  # noqa: E402
from kinect_eval.io.c3d import write_c3d  # noqa: E402
from kinect_eval.io.kinect2_csv import write_kinect2_csv  # noqa: E402
from kinect_eval.io.resources import load_layout  # noqa: E402
from kinect_eval.recordings import SkeletonRecording  # noqa: E402


def fuzz(n: int) -> Callable:
    return settings(max_examples=n, derandomize=True, database=None, deadline=None,
                    suppress_health_check=list(HealthCheck), print_blob=False)


# --------------------------------------------------------------------------- helpers
def run_cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def tree(root: Path) -> dict[str, str]:
    """Every file under ``root`` with its sha256 (folders as 'dir')."""
    out = {}
    for p in sorted(root.rglob("*")):
        key = str(p.relative_to(root))
        if p.is_symlink() or not p.is_file():
            out[key] = "dir" if p.is_dir() else "other"
        else:
            out[key] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def check_refusal(rc: int, out: str, err: str, names: list[str]) -> None:
    assert rc != 0, out
    assert "Traceback" not in out + err
    assert err.startswith("error: "), err
    first = err.splitlines()[0]
    assert any(n in first for n in names), (names, err)


def inspect_case(data: bytes, suffix: str, check_numbers: Callable[[Path], None]) -> None:
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        f = root / f"in{suffix}"
        f.write_bytes(data)
        before = tree(root)
        rc, out, err = run_cli(["inspect", str(f)])
        assert tree(root) == before  # nothing written, input unchanged
        if rc == 0:
            assert "Traceback" not in out + err and out.startswith(
                ("file:", "subjects:")), out
            check_numbers(f)
        else:
            check_refusal(rc, out, err, [str(f)])
            assert err.count("\n") == 1, err  # one line


def body(layout_name: str, n: int = 8) -> SkeletonRecording:
    lay = load_layout(layout_name)
    up = lay.up_vector()
    rng = np.random.default_rng(11)
    base = rng.uniform(-0.2, 0.2, size=(lay.n_joints, 3)) + [0.0, 0.0, 2.5]
    base[lay.canonical_index("head")] += 0.8 * up
    for s in ("foot_l", "foot_r"):
        base[lay.canonical_index(s)] -= 0.8 * up
    pos = base[None] + rng.normal(scale=0.003, size=(n, lay.n_joints, 3))
    state = np.full((n, lay.n_joints), 2, dtype=np.int8)
    return SkeletonRecording(lay.sensor_model, lay, 1.0 + np.arange(n) / 30.0, pos, state,
                             body_id=1, has_state=lay.state_kind != "none")


_TMP = Path(tempfile.mkdtemp(prefix="kinect-eval-fuzz-"))
atexit.register(shutil.rmtree, _TMP, True)
PIG = ("LFHD", "RFHD", "LBHD", "RBHD", "C7", "CLAV", "LASI", "RASI", "LKNE", "RKNE",
       "LANK", "RANK", "LTOE", "RTOE", "LHEE", "RHEE")


def _base_files() -> dict[str, bytes]:
    rng = np.random.default_rng(2)
    pos = rng.uniform([-0.2, -0.15, 0.3], [0.2, 0.15, 1.5], size=(len(PIG), 3))
    for k, lab in enumerate(PIG):
        if lab.endswith("HD"):
            pos[k, 2] = 1.75
        if lab[1:] in ("TOE", "HEE"):
            pos[k, 2] = 0.02
    pos = pos[None] + rng.normal(scale=0.002, size=(6, len(PIG), 3))
    out = {}
    write_c3d(_TMP / "m.c3d", PIG, pos, 100.0, first_frame=5)
    write_kinect2_csv(_TMP / "k2.csv", body("kinect2_25"))
    write_azure_csv(_TMP / "az.csv", body("azure_32"))
    write_azure_json(_TMP / "az.json", body("azure_32"), sdk_version="1.1.0")
    for name in ("m.c3d", "k2.csv", "az.csv", "az.json"):
        out[name] = (_TMP / name).read_bytes()
    return out


BASE = _base_files()


# --------------------------------------------------------------------------- C3D
def _c3d_numbers(f: Path) -> None:
    """A C3D that loads: its markers equal the file's float32 values (mm), read here."""
    from kinect_eval.io.c3d import load_c3d

    b = f.read_bytes()
    rec = load_c3d(f)
    n_points, first, last = struct.unpack("<HxxHH", b[2:10])
    data_start = struct.unpack("<H", b[16:18])[0]
    n = last - first + 1
    assert rec.n_frames == n and rec.first_frame == first
    vals = np.frombuffer(b, dtype="<f4", count=n * n_points * 4,
                         offset=(data_start - 1) * 512).reshape(n, n_points, 4)
    idx = [PIG.index(lab) for lab in rec.labels]
    xyz = vals[:, idx, :3].astype(float) / 1000.0
    ok = rec.valid
    assert np.allclose(rec.positions_m[ok], xyz[ok], rtol=1e-12, atol=0.0)
    assert np.isnan(rec.positions_m[~ok]).all()


@fuzz(80)
@given(kind=st.sampled_from(["flip", "word", "truncate", "data"]),
       pos=st.integers(0, len(BASE["m.c3d"]) - 1), bit=st.integers(0, 7),
       word=st.integers(0, 11), value=st.integers(0, 65535))
def test_fuzz_c3d(kind: str, pos: int, bit: int, word: int, value: int) -> None:
    b = bytearray(BASE["m.c3d"])
    if kind == "flip":
        b[pos % 1536] ^= 1 << bit  # header and parameter section
    elif kind == "word":
        b[2 * word : 2 * word + 2] = struct.pack("<H", value)
    elif kind == "truncate":
        b = b[:pos]
    else:
        b[1536 + pos % (len(b) - 1536)] ^= 1 << bit
    inspect_case(bytes(b), ".c3d", _c3d_numbers)


# --------------------------------------------------------------------------- text tables
TOKENS = ["", "nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e400", "abc", "0x10", "1;5",
          "1,5", "-0", "1e-320", " 2 ", "\u00e9", "0", "99999999999999999999", "2", "-1"]


def _table(f: Path, sep: str) -> tuple[list[str], list[list[str]]]:
    raw = f.read_bytes()  # UTF-16 LE without BOM (the "utf16" mutation) or UTF-8
    text = raw.decode("utf-16-le") if raw[1:2] == b"\x00" else raw.decode("utf-8-sig")
    rows = [r for r in csv.reader(io.StringIO(text), delimiter=sep)
            if r and not r[0].startswith("#")]
    return [c.strip() for c in rows[0]], [[c.strip() for c in r] for r in rows[1:]]


def _not_absurd(xyz_m: np.ndarray, name: str) -> None:
    """A file that loaded holds no coordinate the rules refuse (docs/formats.md): no inf, none
    farther than 100 m."""
    assert not np.isinf(xyz_m).any(), f"{name}: an infinite coordinate was accepted"
    assert not (np.abs(xyz_m[np.isfinite(xyz_m)]) > 100.0).any(), f"{name}: absurd accepted"


def _num(c: str) -> float:
    return float(c) if c else float("nan")


def _skeleton_numbers(sep: str, time_col: str, id_col: str, time_scale: float,
                      col: Callable[[str, str], str], scale: float) -> Callable[[Path], None]:
    def check(f: Path) -> None:
        from kinect_eval.io.detect import load_skeleton

        rec = load_skeleton(f)
        header, rows = _table(f, sep)
        mine = [r for r in rows if len(r) >= len(header) and int(float(r[header.index(id_col)]))
                == rec.body_id]
        assert len(mine) == rec.n_frames
        t = np.array([_num(r[header.index(time_col)]) for r in mine]) * time_scale
        assert np.array_equal(rec.time_s, t)
        for j, name in enumerate(rec.layout.joints):
            cols = [col(name, a) for a in "xyz"]
            if cols[0] not in header:
                continue
            xyz = np.array([[_num(r[header.index(c)]) for c in cols] for r in mine]) * scale
            _not_absurd(xyz, name)
            # documented: a joint is missing when any coordinate is, or when it is (0, 0, 0)
            xyz[np.all(xyz == 0.0, axis=1) | np.isnan(xyz).any(axis=1)] = np.nan
            assert np.array_equal(rec.positions_m[:, j], xyz, equal_nan=True), name
    return check


def _mutate_lines(text: str, kind: str, line: int, cell: int, token: str, cut: int,
                  sep: str) -> bytes:
    lines = text.splitlines()
    i = line % len(lines)
    if kind == "cell":
        cells = lines[i].split(sep)
        cells[cell % len(cells)] = token
        lines[i] = sep.join(cells)
    elif kind == "drop":
        del lines[i]
    elif kind == "dup":
        lines.insert(i, lines[i])
    elif kind == "swap":
        j = (i + 1) % len(lines)
        lines[i], lines[j] = lines[j], lines[i]
    elif kind == "cut":
        return "\n".join(lines).encode()[: cut % (len(text) + 1)]
    elif kind == "nul":
        lines[i] = lines[i][:3] + "\x00" + lines[i][3:]
    elif kind == "utf16":
        return "\n".join(lines).encode("utf-16-le")
    elif kind == "latin1":
        lines[i] = lines[i] + "\u00e9"
        return "\n".join(lines).encode("latin-1")
    return ("\n".join(lines) + "\n").encode()


TEXT_KINDS = ["cell", "cell", "cell", "drop", "dup", "swap", "cut", "nul", "utf16", "latin1"]


@fuzz(60)
@given(kind=st.sampled_from(TEXT_KINDS), line=st.integers(0, 20), cell=st.integers(0, 200),
       token=st.sampled_from(TOKENS), cut=st.integers(0, 10**6))
def test_fuzz_kinect2_csv(kind: str, line: int, cell: int, token: str, cut: int) -> None:
    data = _mutate_lines(BASE["k2.csv"].decode(), kind, line, cell, token, cut, ",")
    inspect_case(data, ".csv", _skeleton_numbers(",", "time_s", "body_id", 1.0,
                                                 lambda j, a: f"{j}_{a}", 1.0))


@fuzz(50)
@given(kind=st.sampled_from(TEXT_KINDS), line=st.integers(0, 20), cell=st.integers(0, 200),
       token=st.sampled_from(TOKENS), cut=st.integers(0, 10**6))
def test_fuzz_azure_csv(kind: str, line: int, cell: int, token: str, cut: int) -> None:
    data = _mutate_lines(BASE["az.csv"].decode(), kind, line, cell, token, cut, ";")
    inspect_case(data, ".csv", _skeleton_numbers(";", "timestamp", "body_idx", 1e-6,
                                                 lambda j, a: f"{j} ({a})", 1e-3))


# --------------------------------------------------------------------------- JSON
JSON_VALUES = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70),
                        st.floats(allow_nan=False, allow_infinity=False),
                        st.text(max_size=5), st.just([]), st.just({}), st.just([[1, 2]]))


def _json_numbers(f: Path) -> None:
    from kinect_eval.io.detect import load_skeleton

    rec = load_skeleton(f)
    doc = json.loads(f.read_text())
    names = [n.strip().upper() for n in doc["joint_names"]]
    got = [(fr["timestamp_usec"], b) for fr in doc["frames"] for b in fr.get("bodies", [])
           if b["body_id"] == rec.body_id]
    assert len(got) == rec.n_frames
    assert np.array_equal(rec.time_s, np.array([float(t) for t, _ in got]) * 1e-6)
    for k, name in enumerate(names):
        j = rec.layout.index_of(name)
        xyz = np.array([[np.nan if v is None else float(v) for v in b["joint_positions"][k]]
                        for _, b in got]) * 1e-3
        _not_absurd(xyz, name)
        xyz[np.all(xyz == 0.0, axis=1) | np.isnan(xyz).any(axis=1)] = np.nan
        assert np.array_equal(rec.positions_m[:, j], xyz, equal_nan=True), name


@fuzz(60)
@given(kind=st.sampled_from(["value", "value", "delete", "cut", "deep", "rename"]),
       path=st.lists(st.integers(0, 40), min_size=1, max_size=6), value=JSON_VALUES,
       cut=st.integers(0, 10**6))
def test_fuzz_azure_json(kind: str, path: list[int], value: object, cut: int) -> None:
    doc = json.loads(BASE["az.json"])
    if kind in ("cut", "deep"):
        text = json.dumps(doc)
        text = text[: cut % len(text)] if kind == "cut" else (
            text[:-1] + ', "x": ' + "[" * 50_000 + "]" * 50_000 + "}")
        inspect_case(text.encode(), ".json", _json_numbers)
        return
    node: object = doc
    parent: object = None
    key: object = None
    for step in path:  # walk into the document
        if isinstance(node, dict) and node:
            key = sorted(node)[step % len(node)]
        elif isinstance(node, list) and node:
            key = step % len(node)
        else:
            break
        parent, node = node, node[key]  # type: ignore[index]
    if parent is not None:
        if kind == "value":
            parent[key] = value  # type: ignore[index]
        elif kind == "delete":
            del parent[key]  # type: ignore[attr-defined]
        elif isinstance(parent, dict):
            parent[str(key) + "_x"] = parent.pop(key)
    inspect_case(json.dumps(doc).encode(), ".json", _json_numbers)


# --------------------------------------------------------------------------- manifest
_spec = importlib.util.spec_from_file_location(
    "_fuzz_validate_helpers", Path(__file__).resolve().parents[1] / "session" / "test_validate.py")
assert _spec is not None and _spec.loader is not None
_tv = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_tv)
SESSION = _tv.write_session(_TMP / "S")
MANIFEST = (SESSION / "session.toml").read_text()
MANIFEST_TOKENS = ['"kinect3"', "1e400", "nan", '"../../etc/passwd"', '""', "[]", "{}",
                   '"' + "t" * 100 + '"', "-1", "true", '"squat"', '"no/such.c3d"', "3",
                   '"wavnig"', "{ a = 1 }", '"\u00e9"', "[[[[[[1]]]]]]"]


@fuzz(40)
@given(kind=st.sampled_from(["value", "value", "value", "drop", "unknown", "bytes"]),
       line=st.integers(0, 40), token=st.sampled_from(MANIFEST_TOKENS))
def test_fuzz_manifest(kind: str, line: int, token: str) -> None:
    lines = MANIFEST.splitlines()
    i = line % len(lines)
    data: bytes
    if kind == "value" and "=" in lines[i]:
        lines[i] = lines[i].split("=", 1)[0] + "= " + token
    elif kind == "drop":
        del lines[i]
    elif kind == "unknown":
        lines.insert(i, "colour = 1")
    data = ("\n".join(lines) + "\n").encode()
    if kind == "bytes":
        data = data[:i] + b"\xff\xfe\x00" + data[i:]
    with tempfile.TemporaryDirectory() as d:
        root = Path(d) / "S"
        shutil.copytree(SESSION, root)
        (root / "session.toml").write_bytes(data)
        before = tree(Path(d))
        rc, out, err = run_cli(["validate", str(root)])
        assert tree(Path(d)) == before
        assert "Traceback" not in out + err
        if rc != 0:
            assert err.startswith("error: "), err
            for ln in err.splitlines()[1:]:  # a list of problems: each names file and key
                assert ln.startswith("session.toml: ") or str(root) in ln, ln
            assert "session.toml" in err or str(root) in err
        else:
            assert "no problems found" in out


# --------------------------------------------------------------------------- output folder
OUT_KINDS = ["file", "under_file", "long", "sys", "proc", "full", "inside", "dangling",
             "link_to_file", "link_to_empty", "new_nested"]


@fuzz(20)
@given(kind=st.sampled_from(OUT_KINDS), depth=st.integers(0, 3))
def test_fuzz_output_folder(kind: str, depth: int) -> None:
    import kinect_eval.pipeline.run as pl
    from kinect_eval.errors import KinectEvalError

    class Reached(KinectEvalError):
        pass

    def reached(*a: object, **k: object) -> None:
        raise Reached("reached validation")

    with tempfile.TemporaryDirectory() as d:
        base = Path(d)
        sess = base / "S"
        shutil.copytree(SESSION, sess)
        nest = base.joinpath(*[f"n{k}" for k in range(depth)])
        valid = kind in ("link_to_empty", "new_nested")
        if kind in ("file", "under_file", "link_to_file", "full", "link_to_empty"):
            nest.mkdir(parents=True, exist_ok=True)
        if kind == "file":
            out = nest / "f.txt"
            out.write_text("x")
        elif kind == "under_file":
            (nest / "f.txt").write_text("x")
            out = nest / "f.txt" / "out"
        elif kind == "long":
            out = nest / ("o" * 251)
        elif kind == "sys":
            out = Path("/sys") / f"kinect-eval-{depth}"
        elif kind == "proc":
            out = Path("/proc") / f"kinect-eval-{depth}" / "x"
        elif kind == "full":
            out = nest / "full"
            out.mkdir()
            (out / "keep.txt").write_text("mine")
        elif kind == "inside":
            out = sess / "results"
        elif kind == "dangling":
            out = base / "dangling"
            out.symlink_to(base / "nowhere")
        elif kind == "link_to_file":
            (nest / "f.txt").write_text("x")
            out = base / "lnk"
            out.symlink_to(nest / "f.txt")
        elif kind == "link_to_empty":
            (nest / "empty").mkdir()
            out = base / "lnk"
            out.symlink_to(nest / "empty")
        else:
            out = nest / "a" / "b" / "out"
        before = tree(base)
        saved = pl.check_session
        pl.check_session = reached  # type: ignore[assignment]
        try:
            rc, o, err = run_cli(["run", str(sess), "--out", str(out), "--quiet"])
        finally:
            pl.check_session = saved  # type: ignore[assignment]
        assert tree(base) == before  # nothing written, nothing changed
        assert rc != 0 and "Traceback" not in o + err and err.count("\n") == 1, err
        if valid:
            assert "reached validation" in err, err
        else:
            assert "reached validation" not in err, err
            check_refusal(rc, o, err, [str(out)])
