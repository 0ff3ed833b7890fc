"""The raw C3D header is read and compared with the POINT parameters.

The byte offsets here are written from the C3D specification (header words, parameter
records), not taken from the loader: a parameter record is ``name length, group id, name,
2-byte offset, type, number of dimensions, dimensions, data``.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from kinect_eval.errors import InputFileError
from kinect_eval.io.c3d import dec_float, load_c3d, read_c3d_raw, write_c3d

PIG = ("LFHD", "RFHD", "LBHD", "RBHD", "C7", "CLAV", "LASI", "RASI", "LKNE", "RKNE",
       "LANK", "RANK", "LTOE", "RTOE", "LHEE", "RHEE")


@pytest.fixture
def c3d_bytes(tmp_path: Path) -> bytes:
    rng = np.random.default_rng(5)
    pos = rng.uniform([-0.2, -0.15, 0.05], [0.2, 0.15, 1.65], size=(len(PIG), 3))
    for k, lab in enumerate(PIG):
        pos[k, 2] = 1.75 if lab.endswith("HD") else (0.02 if lab[1:] in ("TOE", "HEE")
                                                    else pos[k, 2])
    pos = pos[None] + rng.normal(scale=0.002, size=(90, len(PIG), 3))
    f = tmp_path / "src.c3d"
    write_c3d(f, PIG, pos, 100.0, first_frame=11)
    return f.read_bytes()


def _value_offset(data: bytes, group: str, name: str) -> tuple[int, int]:
    """(offset of the value, its type) of parameter GROUP:NAME, found from the spec's layout."""
    base = 512 * (data[0] - 1)
    g = data.index(group.encode(), base)
    gid = struct.unpack("b", data[g - 1 : g])[0]
    assert gid < 0
    i = -1
    for n in (len(name), 256 - len(name)):  # a negative name length marks a locked parameter
        i = data.find(bytes([n, -gid]) + name.encode(), base)
        if i >= 0:
            break
    assert i >= 0
    q = i + 2 + len(name)
    kind = struct.unpack("b", data[q + 2 : q + 3])[0]
    nd = data[q + 3]
    return q + 4 + nd, kind


def _write(tmp_path: Path, data: bytes | bytearray, name: str = "bad.c3d") -> Path:
    f = tmp_path / name
    f.write_bytes(bytes(data))
    return f


def _refused(f: Path, *words: str) -> str:
    with pytest.raises(InputFileError) as ei:
        load_c3d(f)
    msg = str(ei.value)
    assert str(f) in msg and "\n" not in msg
    for w in words:
        assert w in msg, msg
    return msg


def test_valid_file_passes_and_header_is_read(tmp_path: Path, c3d_bytes: bytes) -> None:
    f = _write(tmp_path, c3d_bytes, "ok.c3d")
    r = load_c3d(f)
    assert r.n_frames == 90 and r.first_frame == 11
    raw = read_c3d_raw(f, c3d_bytes)
    assert raw.processor == 84 and raw.n_points == len(PIG)
    assert (raw.first_frame, raw.last_frame) == (11, 100)
    assert raw.rate_hz == 100.0 and raw.scale < 0
    assert struct.unpack("<H", c3d_bytes[16:18])[0] == raw.data_start  # header word 9


def test_first_frame_past_last_frame(tmp_path: Path, c3d_bytes: bytes) -> None:
    b = bytearray(c3d_bytes)
    b[7] ^= 16  # word 4 (first frame), high byte: 11 -> 4107
    _refused(_write(tmp_path, b), "first frame (word 4) 4107", "last frame (word 5) 100")


def test_point_frames_contradicts_header(tmp_path: Path, c3d_bytes: bytes) -> None:
    b = bytearray(c3d_bytes)
    off, kind = _value_offset(b, "POINT", "FRAMES")
    assert kind == 2
    b[off : off + 2] = struct.pack("<h", 10)
    _refused(_write(tmp_path, b), "POINT:FRAMES = 10", "11..100", "90")


def test_point_used_one_too_many(tmp_path: Path, c3d_bytes: bytes) -> None:
    b = bytearray(c3d_bytes)
    off, _ = _value_offset(b, "POINT", "USED")
    b[off : off + 2] = struct.pack("<h", len(PIG) + 1)
    _refused(_write(tmp_path, b), f"POINT:USED = {len(PIG) + 1}", f"{len(PIG)} points")


def test_header_data_start_of_1(tmp_path: Path, c3d_bytes: bytes) -> None:
    b = bytearray(c3d_bytes)
    b[16:18] = struct.pack("<H", 1)  # word 9
    _refused(_write(tmp_path, b), "DATA_START", "word 9")


def test_header_rate_contradicts_point_rate(tmp_path: Path, c3d_bytes: bytes) -> None:
    b = bytearray(c3d_bytes)
    b[20:24] = struct.pack("<f", 250.0)  # words 11-12
    _refused(_write(tmp_path, b), "POINT:RATE = 100 Hz", "250 Hz")


def test_absurd_rate_refused(tmp_path: Path, c3d_bytes: bytes) -> None:
    b = bytearray(c3d_bytes)
    off, kind = _value_offset(b, "POINT", "RATE")
    assert kind == 4
    b[off : off + 4] = struct.pack("<f", 1e-30)
    b[20:24] = struct.pack("<f", 1e-30)
    _refused(_write(tmp_path, b), "rate", "1e-30 Hz")


def test_unknown_processor_refused(tmp_path: Path, c3d_bytes: bytes) -> None:
    b = bytearray(c3d_bytes)
    b[512 * (b[0] - 1) + 3] = 87
    _refused(_write(tmp_path, b), "processor type 87", "Intel", "DEC")


def test_dec_float_matches_the_vax_definition() -> None:
    # VAX F: sign bit 15, 8-bit exponent bias 128, fraction 0.1fff... in the first 16-bit word
    def vax(x: float) -> bytes:
        m, e = np.frexp(abs(x))  # x = m 2^e, m in [0.5, 1): VAX's hidden-bit form
        frac = int(round((m * 2 - 1) * (1 << 23)))  # 23 bits after the hidden 1 (0.1 binary)
        word1 = (0x8000 if x < 0 else 0) | ((e + 128) << 7) | (frac >> 16)
        word2 = frac & 0xFFFF
        return struct.pack("<HH", word1, word2)

    for x in (1.0, 100.0, -0.01, 120.0, 1.0e-3, 3.5e4):
        assert dec_float(vax(x)) == pytest.approx(x, rel=1e-7)
    assert dec_float(bytes(4)) == 0.0


def test_dec_header_and_parameters_are_read(tmp_path: Path, c3d_bytes: bytes) -> None:
    """An Intel file turned DEC in its header and POINT floats reads the same numbers."""
    b = bytearray(c3d_bytes)

    def to_dec(x: float) -> bytes:
        le = struct.pack("<f", x * 4.0)
        return bytes((le[2], le[3], le[0], le[1]))

    b[512 * (b[0] - 1) + 3] = 85
    b[12:16] = to_dec(struct.unpack("<f", c3d_bytes[12:16])[0])
    b[20:24] = to_dec(100.0)
    for name in ("RATE", "SCALE"):
        off, kind = _value_offset(b, "POINT", name)
        assert kind == 4
        b[off : off + 4] = to_dec(struct.unpack("<f", c3d_bytes[off : off + 4])[0])
    raw = read_c3d_raw(tmp_path / "dec.c3d", bytes(b))
    assert raw.processor == 85 and raw.rate_hz == pytest.approx(100.0)
    assert raw.number("POINT", "RATE") == pytest.approx(100.0)
    assert raw.number("POINT", "USED") == len(PIG)


def test_real_files_still_pass(real_data: Path) -> None:
    for f in sorted(real_data.glob("*/*.c3d")):
        raw = read_c3d_raw(f, f.read_bytes())
        assert raw.number("POINT", "USED") == raw.n_points
        assert load_c3d(f, subject="Derrick" if "2players" in f.name else None).n_frames > 0


def test_real_file_bit_flip_refused(real_data: Path, tmp_path: Path) -> None:
    b = bytearray((real_data / "gaitalytics" / "test_small.c3d").read_bytes())
    b[7] ^= 16
    _refused(_write(tmp_path, b), "first frame (word 4) 4345", "last frame (word 5) 585")
