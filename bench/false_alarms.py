"""False alarms of the innovation gate and the swap detector on swap-free sessions.

Simulates sessions of a protocol with the left/right swaps and the glitches switched off (a
profile written here: ``swap_rate_per_min = 0``, ``glitch_probability = 0`` for every sensor
model, so every gated row and every swap episode is a false alarm), runs the variants with
the gate and the swap detector, and prints per sensor model and variant: the share of joint
measurements the gate dropped against its nominal ``1 - gate_probability`` with the 95 %
binomial interval of that nominal rate, and the swap episodes per camera-minute.

    python bench/false_alarms.py --seeds 1000,1001,1002 [--protocol colombel2020]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from scipy.stats import binom

from kinect_eval.pipeline.run import RunOptions, run_session
from kinect_eval.session.protocol_file import load_protocol, read_protocol_table
from kinect_eval.simulate import temporary_session

VARIANTS = ("noH_swap_gate_rts", "H_swap_gate_rts", "noH_gate")


def _profile(protocol: str, folder: Path) -> Path:
    _, table = read_protocol_table(protocol)
    models = table.get("sensor_models", {})
    lines = ['name = "no_swaps_no_glitches"',
             'description = "the protocol without left/right swaps and glitches"',
             'breaks = "nothing: every gated row and swap episode is a false alarm"', ""]
    for m in models:
        lines += [f"[override.sensor_models.{m}]", "glitch_probability = 0.0"]
        if "swap_rate_per_min" in models[m]:
            lines.append("swap_rate_per_min = 0.0")
        lines.append("")
    path = folder / "no_swaps_no_glitches.toml"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", default="colombel2020")
    ap.add_argument("--seeds", default="1000,1001,1002")
    ap.add_argument("--repetitions", type=int, default=3)
    a = ap.parse_args()
    p_gate = 1.0 - load_protocol(a.protocol).fusion.gate_probability
    acc: dict[tuple[str, str], dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        prof = _profile(a.protocol, Path(tmp))
        for seed in (int(s) for s in a.seeds.split(",")):
            with temporary_session(a.protocol, str(prof), seed, repetitions=a.repetitions,
                                   true_offsets=True) as sim:
                res = run_session(sim.root, None, RunOptions(jobs=2, variants=VARIANTS))
            for t in res.trials:
                minutes = {c.sensor_id: c.n_frames / 30.0 / 60.0 for c in t.cameras}
                for f in t.fused:
                    d = acc.setdefault((f.sensor_model, f.variant),
                                       {"gated": 0, "tests": 0, "episodes": 0, "cam_min": 0})
                    d["gated"] += f.n_gated
                    d["tests"] += sum(int(v["rows"]) // 3 for k, v in f.nis.items()
                                      if k != "fused")
                    d["episodes"] += sum(int(s.get("episodes", 0)) for s in f.swaps.values())
                    d["cam_min"] += sum(minutes[s] for s in f.sensors)
    print(f"seeds {a.seeds}; nominal gate rate {p_gate:.4f} per joint measurement")
    print("sensor model  variant              gated / tests      rate    nominal 95 %   "
          "swap episodes / camera-min")
    for (model, variant), d in sorted(acc.items()):
        n = int(d["tests"])
        lo, hi = (binom.ppf(0.025, n, p_gate) / n, binom.ppf(0.975, n, p_gate) / n) if n \
            else (np.nan, np.nan)
        rate = d["gated"] / n if n else np.nan
        swaps = d["episodes"] / d["cam_min"] if d["cam_min"] else np.nan
        has_gate = "gate" in variant
        print(f"{model:13s} {variant:20s} {int(d['gated']):6d} / {n:8d}  "
              f"{rate if has_gate else np.nan:8.5f}  [{lo:.5f}, {hi:.5f}]   "
              f"{swaps if 'swap' in variant else np.nan:6.3f}")


if __name__ == "__main__":
    main()
