"""Do the identification standard errors mean what they say? A seeded Monte Carlo study (issue #12 item 2).

One noise-free log of a truth vessel 10–30 % off the model file (benchmarks/bench_identify.py's
``make_log``: multi-sine τ in all six DOF with a weak sampled-data pose hold, the model's RK4 in
12.5 ms substeps, 20 Hz), then ``--seeds`` noise realisations of 1 cm / 0.1° / 5 mm/s / 0.1°/s, each
identified by both methods. Per method: the fraction of (seed, excited parameter) pairs with
|θ̂ − θ| ≤ 2σ̂ (the goal is ≥ 90 %; a correct σ̂ of a Gaussian estimate gives 95.4 %), the worst
scaled error |θ̂ − θ| / max(|θ|, s_j), and the median |θ̂ − θ| / σ̂.

Usage::

    python scripts/identification_coverage.py [--seeds 30] [--duration 120] [--out coverage.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--duration", type=float, default=120.0, help="log length, s")
    ap.add_argument("--out", type=Path, default=None, help="write the summary as JSON here")
    args = ap.parse_args(argv)
    from bench_identify import make_log

    from rovctl import load_model
    from rovctl.io import write_json
    from rovctl.studies.identify import identify, parameter_scales
    from rovctl.studies.output_error import identify_output_error

    nominal = load_model(ROOT / "models" / "minerva.toml")
    cols, clean, truth = make_log(nominal, args.duration, seed=3)
    noise = np.array([0.01] * 3 + [np.deg2rad(0.1)] * 3 + [0.005] * 3 + [np.deg2rad(0.1)] * 3)
    th = truth.theta_nominal
    ref = parameter_scales(nominal)
    out = {"equation-error": [], "output-error": []}
    X_clean = _clean_states(nominal, args.duration)
    for seed in range(args.seeds):
        rng = np.random.default_rng(1000 + seed)
        data = clean.copy()
        data[:, 7:] = X_clean + rng.normal(0, 1, X_clean.shape) * noise
        t0 = time.perf_counter()
        ee = identify(cols, data, nominal, window=2.0)
        oe = identify_output_error(cols, data, nominal, initial=ee)
        for name, r in (("equation-error", ee), ("output-error", oe)):
            e = r.excited
            err = np.abs(r.theta - th)
            out[name].append({"seed": seed, "excited": int(e.sum()),
                              "z": (err[e] / r.std_error[e]).tolist(),
                              "scaled_error": (err[e] / np.maximum(np.abs(th[e]), ref[e])).tolist()})
        print(f"seed {seed}: {time.perf_counter() - t0:.1f} s; output-error worst "
              f"{max(out['output-error'][-1]['scaled_error']):.4f}, within 2 sigma "
              f"{np.mean(np.array(out['output-error'][-1]['z']) <= 2):.2f}; equation-error within 2 sigma "
              f"{np.mean(np.array(out['equation-error'][-1]['z']) <= 2):.2f}", flush=True)
    summary = {"seeds": args.seeds, "duration_s": args.duration, "rate_hz": 20.0,
               "noise": "1 cm, 0.1 deg, 5 mm/s, 0.1 deg/s (white, Gaussian)"}
    for name, runs in out.items():
        z = np.concatenate([r["z"] for r in runs])
        se = np.concatenate([r["scaled_error"] for r in runs])
        summary[name] = {"coverage_2sigma": float(np.mean(z <= 2.0)), "median_abs_error_over_sigma": float(np.median(z)),
                         "worst_scaled_error": float(se.max()),
                         "fraction_within_3_percent": float(np.mean(se <= 0.03)),
                         "excited_per_seed": [r["excited"] for r in runs]}
    print(json.dumps({k: v for k, v in summary.items()}, indent=2))
    if args.out:
        write_json(args.out, {"summary": summary, "runs": out})
    return 0


def _clean_states(nominal, duration):
    """The noise-free states of ``make_log``'s log (the same simulation, its noise left out)."""
    from bench_identify import make_log

    _, data, _ = make_log(nominal, duration, seed=3, noise=False)
    return data[:, 7:]


if __name__ == "__main__":
    sys.exit(main())
