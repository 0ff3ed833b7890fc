"""constraints.txt: pins read, compared with what is installed (recorded in run.json)."""

from __future__ import annotations

from importlib import metadata

from kinect_eval.report.constraints import CONSTRAINTS_FILE, constraints_check, read_constraints


def test_constraints_check_finds_matches_and_mismatches(tmp_path):
    numpy_v = metadata.version("numpy")
    f = tmp_path / "constraints.txt"
    f.write_text(f"# pins\nnumpy=={numpy_v}\nScipy==0.0.1\nno-such-dist-xyz==1.0\n\n")
    assert read_constraints(f) == {"numpy": numpy_v, "scipy": "0.0.1",
                                   "no-such-dist-xyz": "1.0"}
    got = constraints_check(f)
    assert got["match"] is False and got["checked"] == 3
    assert set(got["mismatches"]) == {"scipy", "no-such-dist-xyz"}
    assert got["mismatches"]["no-such-dist-xyz"]["installed"] == "not installed"
    f.write_text(f"numpy=={numpy_v}\n")
    assert constraints_check(f)["match"] is True
    assert constraints_check(tmp_path / "absent.txt") == {
        "file": None, "match": None, "checked": 0, "mismatches": {}}


def test_the_shipped_constraints_pin_the_core_dependencies():
    pins = read_constraints(CONSTRAINTS_FILE)
    for dist in ("numpy", "scipy", "pandas", "click", "matplotlib", "ezc3d", "pin", "pytest"):
        assert dist in pins, dist
    assert "kinect-eval" not in pins
