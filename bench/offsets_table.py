"""Clock-offset estimates against the truth on simulated sessions: the trust rule's
calibration and the table of docs/calibration.md.

Usage (from the project root, ``.venv/bin/python bench/offsets_table.py ...``)::

    estimates --seeds 100-111 --out reports/offsets_calib.csv [--jobs 2] [--profile P ...]
    rule      --rows reports/offsets_calib.csv            # choose the trust thresholds
    table     --rows reports/offsets_eval.csv [--rule JSON]  # the markdown table
    fused     --seeds 300-301 [--tasks ...]               # fused totals: estimated vs true

``estimates`` simulates every task of the protocol for each seed (no markers: the reference is
the true joint centres at the mocap instants), redraws every clock offset uniformly in
±0.25 s (each Kinect 2 its own clock, the Azure daisy chain one clock, its subordinate delays
kept) and estimates them, none given, within the protocol's window (``[alignment]
.max_offset_s``): each camera alone, and the Azure chain as one sync group (joint estimate).
Each row holds what the trust rule needs (found, interval, peak correlation, second peak,
motion energy) and the error against the truth, so that rules can be compared offline.

The stress profile ``short_episodes`` (episodes of 2-3 s with one repetition, each device cut
on its own) draws its offsets in ±0.5 s and estimates them in a window widened to ±0.6 s, as
a user of such recordings would (``--max-offset-s``): :data:`PROFILE_OFFSETS`. Its offsets
beyond the protocol's window are the point: found when the window is widened.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

FRAME_S = 1.0 / 30.0
OFFSET_RANGE_S = 0.25
#: profile -> (offsets redrawn uniformly within ± this (s), search window (s)); others: the
#: default range and the protocol's window
PROFILE_OFFSETS: dict[str, tuple[float, float]] = {"short_episodes": (0.5, 0.6)}


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def _protocol(profile: str) -> Any:
    from kinect_eval.simulate.protocol import load_simulation_protocol

    if profile == "protocol":
        return load_simulation_protocol("colombel2020")
    try:  # stress profiles of the simulator (protocols/stress/), when present
        return load_simulation_protocol("colombel2020", profile)  # type: ignore[call-arg,unused-ignore]
    except TypeError:
        raise SystemExit(f"profile {profile!r}: this simulator has no stress profiles") from None


def redraw_offsets(arrays: Any, trial: Any, rng: np.random.Generator,
                   range_s: float = OFFSET_RANGE_S) -> dict[str, Any]:
    """Camera recordings of ``trial`` with clock offsets redrawn in ±``range_s`` (Kinect 2: one
    per camera; a shared-clock model: one for all its cameras, relative delays kept). Returns
    ``{sensor: (SkeletonRecording, true_offset_s)}``."""
    from kinect_eval.recordings import SkeletonRecording

    proto = arrays.protocol
    out: dict[str, Any] = {}
    shared: dict[str, float] = {}
    for s in proto.sensors:
        m = proto.models[s.model]
        ct = trial.cameras[s.id]
        if m.clock_shared:
            if s.model not in shared:
                shared[s.model] = float(rng.uniform(-range_s, range_s)) - ct.offset_s
            delta = shared[s.model]
        else:
            delta = float(rng.uniform(-range_s, range_s)) - ct.offset_s
        rec = SkeletonRecording(sensor_model=s.model, layout=ct.layout, time_s=ct.time_s + delta,
                                positions_m=ct.positions_m, state=ct.state,
                                has_state=m.has_state)
        out[s.id] = (rec, ct.offset_s + delta)
    return out


def _row(base: dict[str, Any], est: Any, true_s: float) -> dict[str, Any]:
    return {**base, "true_s": true_s, "est_s": est.offset_s, "found": est.found,
            "ci_low_s": est.ci_low_s, "ci_high_s": est.ci_high_s, "quality": est.quality,
            "second_peak": est.second_peak, "motion_energy": est.motion_energy,
            "error_s": est.offset_s - true_s}


def estimates_for_seed(seed: int, profile: str = "protocol") -> list[dict[str, Any]]:
    """Every estimate of one simulated session (all tasks) as rows."""
    from kinect_eval.alignment.timealign import alignment_pair, estimate_joint_offset
    from kinect_eval.io.resources import read_toml
    from kinect_eval.recordings import JointCentres
    from kinect_eval.simulate.recordings import simulate_arrays
    from kinect_eval.simulate.truth import TRUTH_JOINTS

    proto = _protocol(profile)
    window = float(read_toml(proto.path).get("alignment", {}).get("max_offset_s", 1.0))
    range_s, window = PROFILE_OFFSETS.get(profile, (OFFSET_RANGE_S, window))
    arrays = simulate_arrays(proto, seed, with_markers=False)
    loose = {"max_ci_halfwidth_s": np.inf, "min_quality": -np.inf, "min_peak_margin": -np.inf,
             "min_motion": -np.inf}
    rows: list[dict[str, Any]] = []
    for k, tr in enumerate(arrays.trials):
        rng = np.random.default_rng([seed, k, 16])
        recs = redraw_offsets(arrays, tr, rng, range_s)
        ref = JointCentres(names=tuple(TRUTH_JOINTS), time_s=tr.mocap_time_s,
                           positions_m=tr.truth.joints_m, frame="mocap", source="truth")
        pairs = {sid: alignment_pair(ref, rec) for sid, (rec, _) in recs.items()}
        base = {"seed": seed, "task": tr.timing.task, "profile": profile, "window_s": window,
                "duration_s": float(tr.timing.duration_s)}
        for s in proto.sensors:
            est = estimate_joint_offset([pairs[s.id]], max_lag_s=window, **loose)
            rows.append(_row({**base, "unit": f"{s.model} camera", "sensors": s.id}, est,
                             recs[s.id][1]))
        for model in sorted({s.model for s in proto.sensors if proto.models[s.model]
                             .clock_shared}):
            ids = [s.id for s in proto.sensors if s.model == model]
            est = estimate_joint_offset([pairs[i] for i in ids], max_lag_s=window, **loose)
            rows.append(_row({**base, "unit": f"{model} group", "sensors": "+".join(ids)}, est,
                             recs[ids[0]][1]))
    return rows


def cmd_estimates(args: argparse.Namespace) -> None:
    t0 = time.perf_counter()
    jobs = [(s, p) for p in args.profile for s in _seeds(args.seeds)]
    rows: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for r in pool.map(estimates_for_seed, [j[0] for j in jobs], [j[1] for j in jobs]):
            rows += r
    df = pd.DataFrame(rows)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(args.out, index=False)
    print(f"wrote {args.out}: {len(df)} estimates, {time.perf_counter() - t0:.0f} s wall")


# --------------------------------------------------------------------------- trust rule
def trusted(df: pd.DataFrame, rule: dict[str, float]) -> pd.Series:
    """The trust rule of :func:`kinect_eval.alignment.timealign.estimate_joint_offset` on rows."""
    half = 0.5 * (df["ci_high_s"] - df["ci_low_s"])
    margin = (df["quality"] - df["second_peak"]).fillna(np.inf)
    return (df["found"].astype(bool) & (half <= rule["max_ci_halfwidth_s"])
            & (df["quality"] >= rule["min_quality"]) & (margin >= rule["min_peak_margin"])
            & (df["motion_energy"] >= rule["min_motion"]))


def _within(df: pd.DataFrame) -> pd.Series:
    return df["error_s"].abs() <= FRAME_S


def choose_rule(df: pd.DataFrame, target: float = 0.99,
                min_motion: float = 0.05) -> dict[str, float]:
    """The rule trusting the most estimates whose trusted share within one frame is at least
    ``target`` on ``df`` (the calibration seeds); thresholds from a grid."""
    best: tuple[int, dict[str, float]] | None = None
    for ci in (0.004, 0.006, 0.008, 0.010, 0.012, 0.015, 0.020, 0.025, 0.030, 0.040, 0.050):
        for q in (0.0, 0.1, 0.2, 0.3, 0.4, 0.5):
            for m in (0.0, 0.02, 0.05):
                rule = {"max_ci_halfwidth_s": ci, "min_quality": q, "min_peak_margin": m,
                        "min_motion": min_motion}
                tr = trusted(df, rule)
                n = int(tr.sum())
                if n == 0 or _within(df[tr]).mean() < target:
                    continue
                if best is None or n > best[0]:
                    best = (n, rule)
    if best is None:
        raise SystemExit("no rule reaches the target on these rows")
    return best[1]


def cmd_rule(args: argparse.Namespace) -> None:
    df = pd.read_csv(args.rows)
    rule = choose_rule(df, args.target)
    tr = trusted(df, rule)
    print(json.dumps(rule))
    print(f"calibration rows: {len(df)}; trusted {int(tr.sum())} "
          f"({tr.mean():.0%}); trusted within 33 ms {_within(df[tr]).mean():.1%}")


def table(df: pd.DataFrame, rule: dict[str, float]) -> str:
    df = df.copy()
    df["trusted"] = trusted(df, rule)
    df["abs_ms"] = df["error_s"].abs() * 1e3
    lines = ["| profile | task | estimate | n | trusted | trusted within 33 ms | median abs "
             "error trusted (ms) | max trusted (ms) | untrusted: within 33 ms | median "
             "untrusted (ms) |", "|---|---|---|---|---|---|---|---|---|---|"]
    groups = df.groupby(["profile", "task", "unit"], sort=False)
    for (profile, task, unit), g in groups:
        t, u = g[g["trusted"]], g[~g["trusted"]]
        uf = u[u["found"].astype(bool)]

        def pct(x: pd.Series) -> str:
            return f"{x.mean():.0%}" if len(x) else "–"

        def med(x: pd.Series) -> str:
            return f"{x.median():.1f}" if len(x) else "–"

        lines.append(
            f"| {profile} | {task} | {unit} | {len(g)} | {len(t)} | {pct(_within(t))} | "
            f"{med(t['abs_ms'])} | {t['abs_ms'].max():.1f} | "
            f"{pct(_within(uf))} ({len(u) - len(uf)} not found) | {med(uf['abs_ms'])} |"
            if len(t) else
            f"| {profile} | {task} | {unit} | {len(g)} | 0 | – | – | – | {pct(_within(uf))} "
            f"({len(u) - len(uf)} not found) | {med(uf['abs_ms'])} |")
    tr = df[df["trusted"]]
    found = df[df["found"].astype(bool) & ~df["trusted"]]
    lines.append(f"| **all** | | | {len(df)} | {len(tr)} ({len(tr) / max(len(df), 1):.0%} "
                 f"trusted) | **{_within(tr).mean():.1%}** | "
                 f"{tr['abs_ms'].median():.1f} | {tr['abs_ms'].max():.1f} | "
                 f"{_within(found).mean():.0%} ({int((~df['found'].astype(bool)).sum())} "
                 f"not found) | {found['abs_ms'].median():.1f} |")
    return "\n".join(lines)


def cmd_table(args: argparse.Namespace) -> None:
    df = pd.read_csv(args.rows)
    if args.rule:
        rule = json.loads(args.rule)
    else:
        from kinect_eval.alignment import timealign as ta
        rule = {"max_ci_halfwidth_s": ta.TRUST_MAX_CI_HALFWIDTH_S,
                "min_quality": ta.TRUST_MIN_QUALITY, "min_peak_margin": ta.TRUST_MIN_PEAK_MARGIN,
                "min_motion": ta.TRUST_MIN_MOTION}
    print(table(df, rule))


# --------------------------------------------------------------------------- fused totals
def _sessions_for_seed(seed: int, profile: str, root: Path, repetitions: int | None
                       ) -> tuple[Path, Path, dict[str, dict[str, float]]]:
    """Two copies of one simulated session with offsets redrawn in ±0.25 s: ``estimated/``
    (no offset in the manifest) and ``true/`` (every true offset in ``time_offsets_s``)."""
    import dataclasses
    import tomllib

    from kinect_eval.session.manifest_file import dump_manifest
    from kinect_eval.simulate.recordings import simulate_arrays
    from kinect_eval.simulate.writer import write_session

    proto = _protocol(profile)
    arrays = simulate_arrays(proto, seed, repetitions=repetitions)
    truth: dict[str, dict[str, float]] = {}
    for k, tr in enumerate(arrays.trials):
        recs = redraw_offsets(arrays, tr, np.random.default_rng([seed, k, 16]))
        for sid, (rec, off) in recs.items():
            tr.cameras[sid] = dataclasses.replace(tr.cameras[sid], time_s=rec.time_s,
                                                  offset_s=off)
        truth[tr.id] = {sid: off for sid, (_, off) in recs.items()}
    est_dir = root / f"{profile}_{seed}" / "estimated"
    true_dir = root / f"{profile}_{seed}" / "true"
    write_session(arrays, est_dir, force=True)
    write_session(arrays, true_dir, force=True)
    man = tomllib.loads((true_dir / "session.toml").read_text())
    for t in man["trials"]:
        t["time_offsets_s"] = truth[t["id"]]
    (true_dir / "session.toml").write_text(dump_manifest(man))
    return est_dir, true_dir, truth


def fused_for_seed(seed: int, profile: str, root: str, repetitions: int | None,
                   variants: tuple[str, ...]) -> list[dict[str, Any]]:
    """Fused (and raw) totals of one seed's session run with estimated and with true
    offsets."""
    from kinect_eval.pipeline.run import RunOptions, run_session

    base = Path(root) / f"{profile}_{seed}"
    if (base / "true" / "session.toml").is_file() and (base / "estimated" / "session.toml"
                                                        ).is_file():
        est_dir, true_dir = base / "estimated", base / "true"  # written by an earlier call
        doc = json.loads((true_dir / "truth" / "cameras.json").read_text())
        truth = {t: {s: v["time_offset_s"] for s, v in c.items()}
                 for t, c in doc["trials"].items()}
    else:
        est_dir, true_dir, truth = _sessions_for_seed(seed, profile, Path(root), repetitions)
    rows: list[dict[str, Any]] = []
    totals = {}
    for label, d in (("estimated", est_dir), ("true", true_dir)):
        res = run_session(d, None, RunOptions(variants=variants))
        t2 = res.table2[res.table2["joint"] == "total"]
        totals[label] = {(r.sensor_model, r.source, r.variant,
                          None if pd.isna(r.placement_deg) else float(r.placement_deg)): r.mean_mm
                         for r in t2.itertuples()}
        if label == "estimated":
            errs = [abs(v["offset_s"] - truth[pt["trial"]][sid]) * 1e3
                    for pt in res.summary["per_trial"] for sid, v in pt["time_offsets_s"].items()]
            trusted = [v["trusted"] for pt in res.summary["per_trial"]
                       for v in pt["time_offsets_s"].values()]
    for key, est_mm in totals["estimated"].items():
        model, source, variant, placement = key
        rows.append({"seed": seed, "profile": profile, "sensor_model": model, "source": source,
                     "variant": variant, "placement_deg": placement,
                     "total_estimated_mm": est_mm, "total_true_mm": totals["true"][key],
                     "max_offset_error_ms": max(errs),
                     "untrusted": int(sum(not t for t in trusted))})
    return rows


def cmd_fused(args: argparse.Namespace) -> None:
    t0 = time.perf_counter()
    jobs = [(s, p) for p in args.profile for s in _seeds(args.seeds)]
    rows: list[dict[str, Any]] = []
    variants = tuple(args.variants)
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futs = [pool.submit(fused_for_seed, s, p, args.work, args.repetitions, variants)
                for s, p in jobs]
        for f in futs:
            rows += f.result()
    df = pd.DataFrame(rows)
    df["diff_mm"] = df["total_estimated_mm"] - df["total_true_mm"]
    df.to_csv(args.out, index=False)
    print(f"wrote {args.out}: {len(df)} totals, {time.perf_counter() - t0:.0f} s wall")
    print(df.groupby(["profile", "sensor_model", "source", "variant"], dropna=False)["diff_mm"]
          .agg(lambda x: float(np.max(np.abs(x)))).rename("max |diff| mm").to_string())


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("estimates")
    e.add_argument("--seeds", required=True)
    e.add_argument("--out", required=True)
    e.add_argument("--jobs", type=int, default=1)
    e.add_argument("--profile", nargs="+", default=["protocol"])
    r = sub.add_parser("rule")
    r.add_argument("--rows", required=True)
    r.add_argument("--target", type=float, default=0.99)
    t = sub.add_parser("table")
    t.add_argument("--rows", required=True)
    t.add_argument("--rule", default=None)
    f = sub.add_parser("fused")
    f.add_argument("--seeds", required=True)
    f.add_argument("--out", required=True)
    f.add_argument("--work", required=True, help="folder for the simulated sessions")
    f.add_argument("--jobs", type=int, default=1)
    f.add_argument("--repetitions", type=int, default=None)
    f.add_argument("--variants", nargs="+", default=["H", "noH"])
    f.add_argument("--profile", nargs="+", default=["protocol"])
    args = ap.parse_args(argv)
    {"estimates": cmd_estimates, "rule": cmd_rule, "table": cmd_table,
     "fused": cmd_fused}[args.cmd](args)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    main()
