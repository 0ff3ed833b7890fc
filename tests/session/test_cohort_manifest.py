"""cohort.toml: parsing, every problem named with the file and the key, and the writer."""

from __future__ import annotations

from pathlib import Path

import pytest

from kinect_eval.errors import CohortError, KinectEvalError
from kinect_eval.session.cohort_file import dump_cohort, load_cohort


def _session(folder: Path) -> None:
    folder.mkdir(parents=True)
    (folder / "session.toml").write_text("schema_version = 1\n", encoding="utf-8")


@pytest.fixture
def study(tmp_path: Path) -> Path:
    for s in ("S02", "S01", "S10"):
        _session(tmp_path / s)
    (tmp_path / "notes").mkdir()  # no session.toml: not matched by the glob
    return tmp_path


def _write(root: Path, text: str) -> Path:
    p = root / "cohort.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_glob_and_subject_covariates(study):
    _write(study, 'schema_version = 1\nname = "c"\nglob = "*"\n'
                  '[statistics]\nseed = 4\nbootstrap = 500\n'
                  '[[subjects]]\nid = "S02"\nheight_m = 1.61\nsex = "F"\n')
    co = load_cohort(study)  # the folder holding cohort.toml
    assert [s.subject for s in co.sessions] == ["S01", "S02", "S10"]
    assert co.sessions[1].covariates == {"height_m": 1.61, "sex": "F"}
    assert co.sessions[0].path == (study / "S01").resolve()
    assert (co.seed, co.n_bootstrap, co.confidence, co.name) == (4, 500, 0.95, "c")


def test_problems_are_collected_with_file_and_key(study):
    p = _write(study, 'schema_version = 1\nglobb = "S*"\n[statistics]\nbootstrap = 5\n'
                      '[[subjects]]\nid = "S01"\nheight_m = -1\n'
                      '[[subjects]]\nid = "S01"\n'
                      '[[subjects]]\nid = "S99"\n'
                      '[[subjects]]\nid = "S02"\nsex = 3\n')
    with pytest.raises(CohortError) as exc:
        load_cohort(p)
    msg = str(exc.value)
    assert isinstance(exc.value, KinectEvalError)
    assert msg.startswith("6 problem(s):")
    assert f"{p.resolve()}: globb: unknown key (did you mean 'glob'?" in msg
    assert "statistics.bootstrap: must be an integer of at least 100" in msg
    assert "subjects[0].height_m: must be positive, got -1" in msg
    assert "subjects[1].id: subject 'S01' is listed twice" in msg
    assert "subjects[2].id:" in msg and "S99: no session.toml there" in msg
    assert "subjects[3].sex: must be a non-empty string" in msg


def test_missing_file_version_and_empty_cohort(tmp_path):
    with pytest.raises(CohortError, match="no such cohort file"):
        load_cohort(tmp_path / "nope.toml")
    with pytest.raises(CohortError, match="schema_version: missing"):
        load_cohort(_write(tmp_path, 'name = "x"\n[[subjects]]\nid = "A"\n'))
    with pytest.raises(CohortError, match="lists no session"):
        load_cohort(_write(tmp_path, "schema_version = 1\n"))
    with pytest.raises(CohortError, match="line"):
        load_cohort(_write(tmp_path, "schema_version = = 1\n"))


def test_dump_reads_back(study):
    text = dump_cohort("two", [{"id": "S01", "session": "S01", "height_m": 1.8, "sex": "M"},
                               {"id": "S10", "session": "S10"}], seed=3, bootstrap=300)
    co = load_cohort(_write(study, text))
    assert [s.subject for s in co.sessions] == ["S01", "S10"]
    assert co.sessions[0].covariates == {"height_m": 1.8, "sex": "M"}
    assert (co.seed, co.n_bootstrap) == (3, 300)
