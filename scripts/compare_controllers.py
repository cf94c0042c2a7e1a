#!/usr/bin/env python3
"""PID baseline, MRAC and NMPC on the same missions and seeds: the README's comparison (issues #6, #11).

Usage::

    python scripts/compare_controllers.py --out results/compare [--cases name,name]
        [--controllers pid,mrac,nmpc] [--samples N] [--pid-gains mrac|scenario]

1. The README's cases: each is `rovctl compare SCENARIO --controllers pid,mrac,nmpc` with some
   overrides; every case folder DIR/case<i>/ holds the run folders and comparison.json. Writes
   DIR/summary.md and DIR/summary.json.
2. A paired Monte Carlo: the first N samples of the robustness campaign (campaigns/robustness.toml:
   ±50 % plant parameter errors, 0–0.3 m/s currents from any direction, 10 % sonar drop-outs), every
   controller on each sample's seed, current and errors. Writes DIR/montecarlo.json (one row per run),
   DIR/montecarlo.md (per-controller medians and worst cases) and, unless --no-plots, the figure
   DIR/controller_distributions.png (per-controller distributions of cross-track RMS, altitude RMS
   and thrust effort ∑|u|·dt, the samples paired by lines).

The baseline flies the MRAC's designed error dynamics by default (``--pid-gains mrac``: ω = √K_p,
ζ = K_d/(2√K_p), see rovctl.studies.compare.pid_gains_from_mrac), so PID against MRAC shows what
adaptation buys, and against the NMPC what prediction buys. Every figure is from the truth.
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from rovctl.io import write_json, write_text  # noqa: E402
from rovctl.mission.scenario import load_scenario, merge  # noqa: E402
from rovctl.mission.simulate import run_sampled  # noqa: E402
from rovctl.studies.campaign import load_campaign, run_spec  # noqa: E402
from rovctl.studies.compare import compare, pid_gains_from_mrac  # noqa: E402

SC = ROOT / "scenarios"
CAMPAIGN = ROOT / "campaigns" / "robustness.toml"
CASES = {
    "thesis_simulation": (SC / "thesis_simulation.toml", {}),
    "survey": (SC / "survey.toml", {}),
    "survey, ±30 % plant parameter errors": (SC / "survey.toml", {"plant": {"parameter_error": 0.3}}),
    "survey, 0.3 m/s current": (SC / "survey.toml", {"current": {"speed": 0.3}}),
    "survey, vertical_1 fails at 200 s": (
        SC / "survey.toml", {"faults": {"failed_thrusters": [{"name": "vertical_1", "time": 200.0}]}}),
    "survey beyond saturation (0.6 m/s, 0.3 m/s current along the lines)": (
        SC / "survey.toml", {"survey": {"speed": 0.6}, "current": {"speed": 0.3, "direction_deg": 0.0}}),
}


def _scaled_mass_and_damping(factor: float) -> dict:
    """plant.theta overrides: every non-zero M_*, D_l_*, D_q_* of Minerva's file × ``factor``."""
    from rovctl import load_model

    theta = load_model(ROOT / "models" / "minerva.toml").theta_dict()
    return {k: factor * v for k, v in theta.items() if k.startswith(("M_", "D_l_", "D_q_")) and v != 0.0}


# issue 11's cases: where the NMPC without a disturbance model fell short of the MRAC
CASES.update({
    "survey, plant M and D ×1.5": (SC / "survey.toml", {"plant": {"theta": _scaled_mass_and_damping(1.5)}}),
    "survey, 0.3 m/s at 135°, ±50 % plant errors, 20 % sonar drop-outs": (
        SC / "survey.toml", {"current": {"speed": 0.3, "direction_deg": 135.0}, "plant": {"parameter_error": 0.5},
                             "sensors": {"sonar": {"dropout_probability": 0.2}}}),
    "AUV layout (survey_auv.toml), 0.3 m/s at 45°": (
        SC / "survey_auv.toml", {"current": {"speed": 0.3, "direction_deg": 45.0}}),
})
KEYS = (("waypoints_reached", "{:.0f}"), ("rms_position_error_m", "{:.3f}"), ("cross_track_rms_m", "{:.3f}"),
        ("altitude_rms_error_m", "{:.3f}"), ("min_altitude_m", "{:.2f}"), ("coverage_fraction", "{:.3f}"),
        ("saturation_fraction", "{:.3f}"), ("thrust_effort_Ns", "{:.4g}"), ("solve_time_median_ms", "{:.2f}"),
        ("solve_time_max_ms", "{:.1f}"), ("solver_failures", "{:.0f}"))
#: the Monte Carlo's figures: (metric, label, unit)
MC_METRICS = (("cross_track_rms_m", "cross-track RMS", "m"), ("altitude_rms_error_m", "altitude RMS error", "m"),
              ("thrust_effort_Ns", "thrust effort ∑|u|·dt", "N·s"))


def _cell(v, fmt) -> str:
    return "–" if v is None or v != v else fmt.format(v)


def run_cases(chosen, controllers, out: Path, duration, plots, pid_gains) -> dict:
    """The README's cases, every controller on each; returns {case: {controller: metrics}}."""
    summary = {}
    for i, (name, (path, over)) in enumerate(chosen.items()):
        if duration:
            over = merge(over, {"scenario": {"duration": duration}})
        summary[name] = compare(path, controllers, out / f"case{i}", overrides=over, plots=plots,
                                pid_gains=pid_gains)
        print(name, {c: {k: m.get(k) for k, _ in KEYS} for c, m in summary[name].items()}, flush=True)
    write_json(out / "summary.json", summary)
    lines = ["| case | controller | " + " | ".join(k for k, _ in KEYS) + " |", "|---|---|" + "---|" * len(KEYS)]
    for name, by in summary.items():
        for ctl, m in by.items():
            lines.append(f"| {name} | {ctl} | " + " | ".join(_cell(m.get(k), f) for k, f in KEYS) + " |")
    write_text(out / "summary.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return summary


def _pid_overrides(scenario: Path, base: dict, pid_gains: str) -> dict:
    """The baseline's [controller.pid] keys for the campaign's scenario (the MRAC's error dynamics)."""
    if pid_gains != "mrac":
        return {}
    sc = load_scenario(scenario, overrides=merge(base, {"controller": {"type": "pid"}}))
    return pid_gains_from_mrac(sc.mrac, sc.pid.omega) if sc.mrac is not None else {}


def run_montecarlo(controllers, samples: int, out: Path, duration, pid_gains) -> list[dict]:
    """The robustness campaign's first ``samples`` samples, every controller on each (paired)."""
    campaign = load_campaign(CAMPAIGN)
    scenario = Path(campaign.scenario)
    k = campaign.group_size  # the campaign's own controllers per sample: its runs r·k … share a sample
    fixed = {"scenario": {"duration": duration}} if duration else {}
    pid_keys = _pid_overrides(scenario, fixed, pid_gains)
    rows = []
    for i in range(samples):
        spec = run_spec(campaign, i * k)
        for ctl in controllers:
            over = merge(copy.deepcopy(dict(spec.overrides)), fixed)
            over = merge(over, {"controller": {"type": ctl, **({"pid": pid_keys} if ctl == "pid" else {})}})
            m = run_sampled(str(scenario), over, spec.seed)
            values = {key: v for key, v in spec.values.items() if key != "controller"}
            rows.append({"sample": i, "seed": spec.seed, "controller": ctl, **values,
                         **{key: m.get(key) for key in ("mission_complete", "incomplete_reason", "cross_track_rms_m",
                                                        "cross_track_max_m", "altitude_rms_error_m",
                                                        "min_altitude_m", "coverage_fraction", "thrust_effort_Ns",
                                                        "mean_thrust_N", "saturation_fraction", "duration_s",
                                                        "solver_failures")}})
            write_json(out / "montecarlo.json", rows)  # after every run: an interrupted study keeps its runs
            r = rows[-1]
            print(f"sample {i} {ctl}: cross-track {r['cross_track_rms_m']}, altitude {r['altitude_rms_error_m']}, "
                  f"effort {r['thrust_effort_Ns']}", flush=True)
    write_json(out / "montecarlo.json", rows)
    write_text(out / "montecarlo.md", montecarlo_table(rows, controllers))
    print(montecarlo_table(rows, controllers))
    return rows


def _values(rows, ctl, key) -> np.ndarray:
    return np.array([r[key] if r[key] is not None else np.nan for r in rows if r["controller"] == ctl], float)


def montecarlo_table(rows, controllers) -> str:
    """Per controller: runs, complete, cross-track and altitude RMS median / max, effort median / max."""
    lines = ["| controller | runs | complete | min altitude (m) | cross-track RMS median / max (m) | "
             "altitude RMS median / max (m) | thrust effort median / max (N·s) |", "|---|---|---|---|---|---|---|"]
    for ctl in controllers:
        sel = [r for r in rows if r["controller"] == ctl]
        if not sel:
            continue
        xt, alt, eff = (_values(rows, ctl, k) for k in ("cross_track_rms_m", "altitude_rms_error_m",
                                                        "thrust_effort_Ns"))
        low = _values(rows, ctl, "min_altitude_m")
        done = sum(bool(r["mission_complete"]) for r in sel)

        def mm(a, f):
            return f"{_cell(np.nanmedian(a), f)} / {_cell(np.nanmax(a), f)}" if np.any(np.isfinite(a)) else "–"

        lowest = np.nanmin(low) if np.any(np.isfinite(low)) else None
        lines.append(f"| {ctl} | {len(sel)} | {done} | {_cell(lowest, '{:.2f}')} | {mm(xt, '{:.3f}')} | "
                     f"{mm(alt, '{:.3f}')} | {mm(eff, '{:.4g}')} |")
    return "\n".join(lines) + "\n"


def plot_montecarlo(rows, controllers, path: Path) -> Path:
    """Per-controller distributions of the Monte Carlo's figures, the samples paired by grey lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(MC_METRICS), figsize=(4.2 * len(MC_METRICS), 4.2))
    xs = np.arange(len(controllers))
    samples = sorted({r["sample"] for r in rows})
    for ax, (key, label, unit) in zip(axes, MC_METRICS):
        table = np.full((len(samples), len(controllers)), np.nan)
        for r in rows:
            if r[key] is not None:
                table[samples.index(r["sample"]), controllers.index(r["controller"])] = r[key]
        for row in table:
            ax.plot(xs, row, color="0.75", lw=0.8, zorder=1)
        data = [table[np.isfinite(table[:, j]), j] for j in range(len(controllers))]
        ax.boxplot(data, positions=xs, widths=0.45, showfliers=False, zorder=2)
        for j, d in enumerate(data):
            ax.scatter(np.full(d.size, xs[j]), d, s=14, zorder=3)
        ax.set_xticks(xs, controllers)
        ax.set_title(label)
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"robustness samples 0–{len(samples) - 1}, paired (same seed, current and plant errors)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "compare")
    ap.add_argument("--cases", default=None, help="comma-separated subset of the case names' first words "
                    "('none': only the Monte Carlo)")
    ap.add_argument("--controllers", default="pid,mrac,nmpc", help="comma-separated (default pid,mrac,nmpc)")
    ap.add_argument("--samples", type=int, default=4,
                    help="robustness-campaign samples for the paired Monte Carlo (default 4; 0: none)")
    ap.add_argument("--pid-gains", choices=("mrac", "scenario"), default="mrac",
                    help="the baseline's gains: the MRAC's error dynamics (default) or the scenario's/vessel's")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--duration", type=float, default=None, help="cap every run at this many seconds (smoke tests)")
    args = ap.parse_args(argv)
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if args.samples < 0:
        ap.error("--samples must be ≥ 0")
    chosen = CASES
    if args.cases:
        want = [c.strip() for c in args.cases.split(",")]
        chosen = {k: v for k, v in CASES.items() if any(k.startswith(w) for w in want)}
    args.out.mkdir(parents=True, exist_ok=True)
    if chosen:
        run_cases(chosen, controllers, args.out, args.duration, not args.no_plots, args.pid_gains)
    if args.samples:
        rows = run_montecarlo(controllers, args.samples, args.out, args.duration, args.pid_gains)
        if not args.no_plots:
            print(plot_montecarlo(rows, controllers, args.out / "controller_distributions.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
