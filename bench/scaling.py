"""How the cost of ``kinect-eval run`` grows with the length of a recording.

Usage: ``python bench/scaling.py [--out reports/bench.json] [--lengths 30,120,480]``

For each length L (seconds) it simulates one squat trial of the shipped protocol colombel2020
(6 cameras) lasting L seconds (``simulate_session(tasks=["squat"], repetitions=..., duration_s=L)``,
cached under ``build/bench-scaling/``), runs ``kinect-eval run --jobs 1`` on it (default
variants) as a child process, and records its wall time and peak RSS (``os.wait4``'s
``ru_maxrss`` of that child: an honest peak, not a sample). It then fits
``value = constant + slope × recorded seconds`` by least squares for both and writes them under
the key ``scaling`` of ``--out`` (the other keys of an existing file are kept):

    scaling: {lengths: {"30": {recorded_s, wall_s, peak_rss_mb, run_peak_rss_mb}, ...},
              wall_s_per_recorded_s, wall_s_constant, rss_mb_per_recorded_s, rss_mb_constant,
              run_rss_mb_per_recorded_s, run_rss_mb_constant, wall_quadratic_share, meta}

``peak_rss_mb`` is wait4's peak of the command, which also counts the C3D writer's forked
children (with the pages they share with the run); ``run_peak_rss_mb`` is the run's own
(run.json ``memory.peak_rss_mb``, VmHWM: its own pages since it started).

``cpu_s`` (user + system of the child) is given beside the wall time: on a busy machine it
is the honest figure. ``wall_quadratic_share`` is the share of the longest run's wall time
that a quadratic term fitted beside the linear one would explain (≈ 0 when the run is
linear in the length).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from kinect_eval.io.atomic import write_text

ROOT = Path(__file__).resolve().parents[1]
#: one squat repetition of the simulator lasts about 3.1 s
REPETITION_S = 3.0


def simulate(length_s: float, work: Path) -> Path:
    """A single squat trial of ``length_s`` seconds (cached: same inputs, same bytes)."""
    session = work / f"session_{length_s:g}s"
    stamp = session / ".bench-scaling"
    key = f"colombel2020 squat seed 0 {length_s:g} s\n"
    if stamp.is_file() and stamp.read_text() == key:
        return session
    # in a child process: a process this one starts carries this one's resident size into
    # its ru_maxrss (Linux counts the pre-exec copy), so the bench must not hold a simulation
    subprocess.run(
        [sys.executable, "-m", "kinect_eval.cli.main", "simulate", str(session),
         "--protocol", "colombel2020", "--seed", "0", "--tasks", "squat",
         "--repetitions", str(int(math.ceil(length_s / REPETITION_S)) + 1),
         "--duration-s", f"{length_s:g}", "--force"], check=True, stdout=subprocess.DEVNULL)
    write_text(stamp, key)
    return session


def recorded_s(session: Path) -> float:
    from kinect_eval.io.c3d import load_c3d
    from kinect_eval.session.manifest_file import load_session

    s = load_session(session)
    m = load_c3d(s.trials[0].c3d)
    return float(m.time_s[-1] - m.time_s[0])


def run_once(session: Path, out: Path) -> tuple[float, float, float]:
    """``kinect-eval run`` in a child process: (wall s, peak RSS MB, CPU s)."""
    cmd = [sys.executable, "-m", "kinect_eval.cli.main", "run", str(session), "--out", str(out),
           "--force", "--quiet", "--jobs", "1", "--force-memory"]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    assert proc.stderr is not None
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"kinect-eval run failed on {session}:\n{err.decode(errors='replace')}")
    return wall, usage.ru_maxrss / 1024.0, usage.ru_utime + usage.ru_stime  # kB on Linux


def run_own_peak_mb(out: Path) -> float:
    """The run's own peak RSS (MB) as its run.json records it (``memory.peak_rss_mb``:
    VmHWM, its own pages since it started, without the C3D writer's forked children, which
    wait4's peak counts with the pages they share with the run)."""
    return float(json.loads((out / "run.json").read_text())["memory"]["peak_rss_mb"])


def fit_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(slope, constant) of the least-squares line."""
    a = np.stack([x, np.ones_like(x)], axis=1)
    (slope, const), *_ = np.linalg.lstsq(a, y, rcond=None)
    return float(slope), float(const)


def quadratic_share(x: np.ndarray, y: np.ndarray) -> float:
    """Share of the longest run's value explained by the x² term of a quadratic fit."""
    if x.size < 3:
        return float("nan")
    c2 = float(np.polyfit(x, y, 2)[0])
    return c2 * float(x.max()) ** 2 / float(y[np.argmax(x)])


def write_results(rows: dict[str, dict[str, float]], out: Path) -> None:
    """Fit and write ``scaling`` into ``out`` (other keys kept)."""
    x = np.array([r["recorded_s"] for r in rows.values()])
    wall_slope, wall_const = fit_line(x, np.array([r["wall_s"] for r in rows.values()]))
    rss_slope, rss_const = fit_line(x, np.array([r["peak_rss_mb"] for r in rows.values()]))
    own_slope, own_const = fit_line(x, np.array([r["run_peak_rss_mb"] for r in rows.values()]))
    cpu_slope, cpu_const = fit_line(x, np.array([r["cpu_s"] for r in rows.values()]))
    quad = quadratic_share(x, np.array([r["wall_s"] for r in rows.values()]))
    scaling = {
        "lengths": rows,
        "wall_s_per_recorded_s": round(wall_slope, 4),
        "wall_s_constant": round(wall_const, 2),
        "cpu_s_per_recorded_s": round(cpu_slope, 4),
        "cpu_s_constant": round(cpu_const, 2),
        "rss_mb_per_recorded_s": round(rss_slope, 4),
        "rss_mb_constant": round(rss_const, 1),
        "run_rss_mb_per_recorded_s": round(own_slope, 4),
        "run_rss_mb_constant": round(own_const, 1),
        "wall_quadratic_share": None if math.isnan(quad) else round(quad, 3),
        "meta": {
            "protocol": "colombel2020", "task": "squat", "cameras": 6, "jobs": 1,
            "variants": "default", "blas_threads": 1,
            "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "load_average_1min_at_end": round(os.getloadavg()[0], 2),
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        },
    }
    print(f"wall {wall_slope:.3f} s per recorded s + {wall_const:.1f} s "
          f"(quadratic share {scaling['wall_quadratic_share']}); "
          f"peak RSS {rss_slope:.3f} MB per recorded s + {rss_const:.0f} MB")
    data = json.loads(out.read_text()) if out.is_file() else {}
    data["scaling"] = scaling
    write_text(out, json.dumps(data, indent=2) + "\n")
    print(f"wrote {out} (key scaling)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="reports/bench.json")
    ap.add_argument("--lengths", default="30,120,480",
                    help="trial lengths in seconds, comma-separated")
    ap.add_argument("--work", default=str(ROOT / "build" / "bench-scaling"))
    a = ap.parse_args(argv)
    lengths = [float(v) for v in a.lengths.split(",") if v.strip()]
    work = Path(a.work)
    rows: dict[str, dict[str, float]] = {}
    for length in lengths:
        session = simulate(length, work)
        out = work / f"out_{length:g}s"
        wall, rss, cpu = run_once(session, out)
        rec = recorded_s(session)  # after the run: this process stays small while it runs
        own = run_own_peak_mb(out)
        rows[f"{length:g}"] = {"recorded_s": round(rec, 3), "wall_s": round(wall, 2),
                               "cpu_s": round(cpu, 2), "peak_rss_mb": round(rss, 1),
                               "run_peak_rss_mb": round(own, 1)}
        print(f"{length:6g} s trial ({rec:7.1f} s recorded): wall {wall:7.1f} s, "
              f"CPU {cpu:7.1f} s, peak RSS {rss:7.1f} MB (the run itself {own:7.1f} MB)",
              flush=True)
        if len(rows) >= 2:  # written after each length from the second on
            write_results(rows, Path(a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
