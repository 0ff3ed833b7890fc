"""Fit the sensor-model error amplitudes to the paper's RAW columns (never the fused ones).

Targets (``protocols/published/<name>.toml``):

* Table 2, per sensor model, per placement (``raw_0``, ``raw_m80``, ``raw_p80``) and joint: the
  mean and SD of the joint-centre error. The Kinect 2 0° column survives only as its total
  (82 ± 36 mm): its per-joint targets are the per-joint minimum of the two side columns (the
  joint seen un-occluded), scaled so that their mean of means and mean of SDs equal the total.
* Table 3 raw (pooled over placements), per sensor model and segment: mean and SD of the
  absolute segment-length error.

Error definition = the pipeline's (:mod:`kinect_eval.evaluation.evaluate`): each camera frame
against the
truth at the same instant, both in their own body frame, Euclidean distance; mean ± SD over all
frames of all trials. Parameters per cell: a magnitude ``A`` and a shape ``u``: bias
``A cos(u pi/2)``, slow SD per axis ``A sin(u pi/2) / sqrt(3)`` for ``u <= 1``, and for
``u > 1`` no bias and a heavier envelope tail ``kappa = 0.2 + (u - 1)``. Each round simulates
the session (without markers), then ``A *= sqrt((mu*^2 + s*^2) / (mu^2 + s^2))`` and
``u += 1.5 (s*/mu* - s/mu)``. Lengths likewise (bias, SD, tail) per segment.

Run ``python -m kinect_eval.simulate.fit --write`` to rewrite the fitted block of the protocol.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable, Mapping

import numpy as np

from kinect_eval.evaluation.evaluate import (
    joint_errors_m,
    segment_errors_m,
    summarise_columns,
    total_row,
)
from kinect_eval.evaluation.published import Published, load_published
from kinect_eval.io.atomic import write_text
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS, JointLayout
from kinect_eval.simulate.protocol import (
    SimulationProtocol,
    load_simulation_protocol,
    placement_key,
)
from kinect_eval.simulate.recordings import SessionArrays, simulate_arrays
from kinect_eval.simulate.truth import TRUTH_JOINTS

__all__ = ["BEGIN", "Cell", "END", "KAPPA0", "LENGTH_SIGN", "RAW_COLUMNS", "U_MAX",
    "apply_params", "camera_canonical", "comparison_markdown", "fit", "main", "measure",
    "render_fitted", "replace_block", "targets"]

Cell = tuple[float, float]
RAW_COLUMNS = ("raw_0", "raw_m80", "raw_p80")
BEGIN = "# >>> fitted"
END = "# <<< fitted"
KAPPA0 = 0.2
U_MAX = 2.2


# ----------------------------------------------------------------------------- measuring
def camera_canonical(ct_positions: np.ndarray, layout: JointLayout,
                     names: tuple[str, ...]) -> np.ndarray:
    """``(K, len(names), 3)`` canonical joints of a camera's layout-ordered positions."""
    idx = [layout.canonical_index(n) for n in names]
    out = np.full((ct_positions.shape[0], len(names), 3), np.nan)
    for k, i in enumerate(idx):
        if i is not None:
            out[:, k] = ct_positions[:, i]
    return out


def measure(arrays: SessionArrays) -> tuple[dict[str, dict[str, dict[str, Cell]]],
                                           dict[str, dict[str, Cell]]]:
    """Raw per-camera errors of a simulated session, mm: ``(t2, t3)`` with
    ``t2[model][column][joint|total]`` and ``t3[model][segment|total]`` = (mean, sd)."""
    names = TRUTH_JOINTS
    per_cell: dict[tuple[str, str], list[np.ndarray]] = {}
    per_model: dict[str, list[np.ndarray]] = {}
    proto = arrays.protocol
    for tr in arrays.trials:
        for s in proto.sensors:
            ct = tr.cameras[s.id]
            est = camera_canonical(ct.positions_m, ct.layout, names)
            e = joint_errors_m(est, names, ct.truth_m, names, joints=RETAINED_JOINTS)
            per_cell.setdefault((s.model, placement_key(s.placement_deg)), []).append(e)
            _, le = segment_errors_m(est, names, ct.truth_m, names)
            per_model.setdefault(s.model, []).append(le)
    t2: dict[str, dict[str, dict[str, Cell]]] = {}
    for (model, col), chunks in per_cell.items():
        mean, sd, _ = summarise_columns(np.concatenate(chunks) * 1000.0)
        cells = {j: (float(mean[k]), float(sd[k])) for k, j in enumerate(RETAINED_JOINTS)}
        cells["total"] = total_row(mean, sd)
        t2.setdefault(model, {})[col] = cells
    t3: dict[str, dict[str, Cell]] = {}
    for model, chunks in per_model.items():
        mean, sd, _ = summarise_columns(np.concatenate(chunks) * 1000.0)
        cells = {g: (float(mean[k]), float(sd[k])) for k, g in enumerate(SEGMENTS)}
        cells["total"] = total_row(mean, sd)
        t3[model] = cells
    return t2, t3


# ----------------------------------------------------------------------------- targets
def targets(pub: Published, models: list[str]) -> tuple[dict[str, dict[str, dict[str, Cell]]],
                                                        dict[str, dict[str, Cell]], list[str]]:
    """Fit targets (mm) from the raw columns only, and notes on derived cells."""
    t2: dict[str, dict[str, dict[str, Cell]]] = {}
    t3: dict[str, dict[str, Cell]] = {}
    notes: list[str] = []
    for m in models:
        t2[m] = {}
        for col in RAW_COLUMNS:
            cells = {j: pub.table2(m, col, j) for j in RETAINED_JOINTS}
            if all(c is not None for c in cells.values()):
                t2[m][col] = {j: c for j, c in cells.items() if c is not None}
                continue
            tot = pub.table2(m, col, "total")
            sides = [pub.table2(m, c, j) for c in ("raw_m80", "raw_p80") for j in RETAINED_JOINTS]
            if tot is None or any(c is None for c in sides):
                continue
            mins = {j: (min(pub.table2(m, "raw_m80", j)[0], pub.table2(m, "raw_p80", j)[0]),  # type: ignore[index]
                        min(pub.table2(m, "raw_m80", j)[1], pub.table2(m, "raw_p80", j)[1]))  # type: ignore[index]
                    for j in RETAINED_JOINTS}
            km = tot[0] / np.mean([v[0] for v in mins.values()])
            ks = tot[1] / np.mean([v[1] for v in mins.values()])
            t2[m][col] = {j: (v[0] * km, v[1] * ks) for j, v in mins.items()}
            notes.append(f"{m} {col}: per-joint targets derived from the total {tot[0]:g} ± "
                         f"{tot[1]:g} mm (per-joint min of the side columns x {km:.3f} / {ks:.3f})")
        cells3 = {g: pub.table3(m, "raw", g) for g in SEGMENTS}
        t3[m] = {g: c for g, c in cells3.items() if c is not None}
    return t2, t3, notes


# ----------------------------------------------------------------------------- parameters
def _cell_params(a: float, u: float) -> tuple[float, float, float]:
    th = min(u, 1.0) * math.pi / 2
    bias = a * math.cos(th)
    slow = a * math.sin(th) / math.sqrt(3.0)
    tail = KAPPA0 + max(u - 1.0, 0.0)
    return bias, slow, tail


def _len_params(a: float, u: float, sign: float = 1.0) -> tuple[float, float, float]:
    th = min(u, 1.0) * math.pi / 2
    return sign * a * math.cos(th), a * math.sin(th), KAPPA0 + max(u - 1.0, 0.0)


#: sign of the tracker's length bias: the depth cameras' hips are narrower than the Bell hips
#: (Table 2's Azure hip error ~ Table 3's hip-length error: the offset is along the hip axis)
LENGTH_SIGN = {"hip_l": -1.0, "hip_r": -1.0}


def apply_params(proto: SimulationProtocol,
                 jp: Mapping[str, Mapping[str, Mapping[str, tuple[float, float]]]],
                 lp: Mapping[str, Mapping[str, tuple[float, float]]]) -> SimulationProtocol:
    """A protocol whose models carry the cell parameters (A, u) given in metres."""
    models = dict(proto.models)
    for m, model in proto.models.items():
        je = {col: {j: _cell_params(*au) for j, au in cells.items()}
              for col, cells in jp.get(m, {}).items()}
        le = {g: _len_params(*au, LENGTH_SIGN.get(g, 1.0)) for g, au in lp.get(m, {}).items()}
        models[m] = dataclasses.replace(model, joint_error=je or model.joint_error,
                                        length_error=le or model.length_error)
    return dataclasses.replace(proto, models=models)


def fit(
    proto: SimulationProtocol, pub: Published, *, seed: int = 0, rounds: int = 12,
    repetitions: int | None = None, tasks: list[str] | None = None,
    log: Callable[[str], None] = print,
) -> tuple[SimulationProtocol, list[str]]:
    """Fit and return the protocol with fitted tables, and notes."""
    models = sorted({s.model for s in proto.sensors})
    t2, t3, notes = targets(pub, models)
    jp: dict[str, dict[str, dict[str, tuple[float, float]]]] = {}
    lp: dict[str, dict[str, tuple[float, float]]] = {}
    for m in models:
        jp[m] = {col: {j: (math.hypot(*c) / 1000.0 * 0.8, 0.6) if not j.startswith("hip_")
                       else (c[1] / 1000.0, 1.0) for j, c in cells.items()}
                 for col, cells in t2[m].items()}
        lp[m] = {g: (math.hypot(*c) / 1000.0 * 0.8, 0.6) for g, c in t3[m].items()}
    for r in range(rounds):
        t0 = time.time()
        cur = apply_params(proto, jp, lp)
        sim2, sim3 = measure(simulate_arrays(cur, seed, repetitions=repetitions, tasks=tasks,
                                             with_markers=False))
        worst, wcell = 0.0, ""
        for m in models:
            for col, cells in t2[m].items():
                for j, (mu_t, sd_t) in cells.items():
                    mu, sd = sim2[m][col][j]
                    if abs(mu - mu_t) / mu_t > worst:
                        worst, wcell = abs(mu - mu_t) / mu_t, f"{m} {col} {j} {mu:.0f}/{mu_t:.0f}"
                    a, u = jp[m][col][j]
                    if j.startswith("hip_"):
                        # a hip's position is its segment length from the spine base (Table 3)
                        # and the spine-base offset: only its slow wobble is free (SD)
                        jp[m][col][j] = (a * sd_t / max(sd, 1e-9), 1.0)
                        continue
                    a *= math.sqrt((mu_t ** 2 + sd_t ** 2) / max(mu ** 2 + sd ** 2, 1e-9))
                    u = float(np.clip(u + 1.0 * (sd_t / mu_t - sd / max(mu, 1e-9)), 0.0, U_MAX))
                    jp[m][col][j] = (a, u)
            for g, (mu_t, sd_t) in t3[m].items():
                mu, sd = sim3[m][g]
                a, u = lp[m][g]
                a *= math.sqrt((mu_t ** 2 + sd_t ** 2) / max(mu ** 2 + sd ** 2, 1e-9))
                u = float(np.clip(u + 1.0 * (sd_t / mu_t - sd / max(mu, 1e-9)), 0.0, U_MAX))
                lp[m][g] = (a, u)
        log(f"round {r + 1}/{rounds}: worst relative mean error {worst:.1%} ({wcell}) "
            f"({time.time() - t0:.1f} s)")
    return apply_params(proto, jp, lp), notes


# ----------------------------------------------------------------------------- writing
def render_fitted(proto: SimulationProtocol, seed: int, notes: list[str]) -> str:
    """The fitted block of the protocol file (TOML text, mm)."""
    out = [f"{BEGIN}: written by `python -m kinect_eval.simulate.fit --write`; "
           "do not edit by hand",
           f"# fitted on seed {seed}, full protocol, to the raw columns of "
           f"protocols/published/{proto.published}.toml (never the fused ones)"]
    out += [f"# {n}" for n in notes]
    for m, model in proto.models.items():
        for col in RAW_COLUMNS:
            cells = model.joint_error.get(col)
            if not cells:
                continue
            out.append(f"[sensor_models.{m}.joint_error.{col}]   # joint = [bias_mm, "
                       "slow_sd_mm, tail]")
            for j in RETAINED_JOINTS:
                b, s, t = cells[j]
                out.append(f"{j} = [{b * 1000:.1f}, {s * 1000:.1f}, {t:.3f}]")
        if model.length_error:
            out.append(f"[sensor_models.{m}.length_error]   # segment = [bias_mm, sd_mm, tail]")
            for g in SEGMENTS:
                b, s, t = model.length_error[g]
                out.append(f"{g} = [{b * 1000:.1f}, {s * 1000:.1f}, {t:.3f}]")
    out.append(END)
    return "\n".join(out)


def replace_block(text: str, block: str) -> str:
    i, k = text.find(BEGIN), text.find(END)
    if i < 0 or k < 0:
        raise ValueError("protocol file has no fitted block markers")
    return text[:i] + block + text[k + len(END):]


def comparison_markdown(sim2: Mapping[str, Mapping[str, Mapping[str, Cell]]],
                        sim3: Mapping[str, Mapping[str, Cell]], pub: Published) -> str:
    """Simulated beside published, cell by cell (Markdown tables); a lost published cell shows
    the derived target the fit used, in brackets."""
    derived, _, _ = targets(pub, list(sim2))
    lines: list[str] = []
    for m in sim2:
        lines += [f"#### Table 2, {m}, raw", "",
                  "| joint | " + " | ".join(f"{c} sim | {c} paper" for c in RAW_COLUMNS) + " |",
                  "|---" * (1 + 2 * len(RAW_COLUMNS)) + "|"]
        for j in (*RETAINED_JOINTS, "total"):
            row = [j]
            for c in RAW_COLUMNS:
                s = sim2[m].get(c, {}).get(j)
                p = pub.table2(m, c, j)
                row.append(f"{s[0]:.0f} ± {s[1]:.0f}" if s else "")
                d = derived.get(m, {}).get(c, {}).get(j)
                row.append(f"{p[0]:.0f} ± {p[1]:.0f}" if p else
                           f"(lost; target {d[0]:.0f} ± {d[1]:.0f})" if d else "(lost)")
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    for m in sim3:
        lines += [f"#### Table 3, {m}, raw (pooled over placements)", "",
                  "| segment | sim | paper |", "|---|---|---|"]
        for g in (*SEGMENTS, "total"):
            s = sim3[m].get(g)
            p = pub.table3(m, "raw", g)
            lines.append(f"| {g} | {s[0]:.0f} ± {s[1]:.0f} | "
                         + (f"{p[0]:.0f} ± {p[1]:.0f} |" if p else "(absent) |")
                         if s else f"| {g} | | |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", default="colombel2020")
    ap.add_argument("--seed", type=int, default=0, help="seed of the fitting session")
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--check-seed", type=int, default=0,
                    help="seed of the session whose result is printed after the fit")
    ap.add_argument("--write", action="store_true", help="rewrite the protocol's fitted block")
    ap.add_argument("--check-only", action="store_true",
                    help="no fit: simulate the protocol as shipped and print the comparison")
    a = ap.parse_args(argv)
    proto = load_simulation_protocol(a.protocol)
    pub = load_published(proto.published)
    if a.check_only:
        fitted = proto
    else:
        fitted, notes = fit(proto, pub, seed=a.seed, rounds=a.rounds)
    if a.write and not a.check_only:
        text = proto.path.read_text(encoding="utf-8")
        write_text(proto.path, replace_block(text, render_fitted(fitted, a.seed, notes)))
        print(f"wrote the fitted block of {proto.path}")
    t0 = time.time()
    sim2, sim3 = measure(simulate_arrays(fitted, a.check_seed, with_markers=False))
    print(f"# check on seed {a.check_seed} ({time.time() - t0:.1f} s)\n")
    print(comparison_markdown(sim2, sim3, pub))
    return 0


if __name__ == "__main__":
    sys.exit(main())
