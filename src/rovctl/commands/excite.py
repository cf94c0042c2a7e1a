"""``rovctl excite``: design a multi-sine identification manoeuvre that maximises log det of the Fisher
information of θ (D-optimal) within the thrusters' bounds and a position envelope, write it as a
runnable scenario, and report the expected standard errors beside the base scenario's
(docs/identification.md, "Designed excitation")."""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

__all__ = ["register", "run", "write_scenario", "DEFAULT_BASE"]

#: the base scenario: today's identification manoeuvre (rovctl's shipped files)
DEFAULT_BASE = "scenarios/identification.toml"


def register(sub, summary: str) -> None:
    p = sub.add_parser(
        "excite",
        help=summary,
        description="Choose the amplitudes (and phase seed) of the base scenario's multi-sine reference, over its "
        "fixed frequencies, that maximise log det of the output-error Fisher information of θ for the vessel (IPOPT), "
        "with the nominal inverse-dynamics τ within the thrusters' per-DOF capacity and the excursions within the "
        "base scenario's amplitudes. Writes DIR/<base>_designed.toml (runs with `rovctl run`, its log identifies with "
        "`rovctl identify`) and DIR/excitation_design.json, and prints the expected relative standard error per "
        "parameter (noise 1 cm, 0.1°, 5 mm/s, 0.1°/s; the output-error rule for which are excited) of the design, "
        "of the base scenario as it is, of the base scaled into the thruster bounds and of a design with every "
        "amplitude and phase free (which the [excitation] table cannot carry yet).",
    )
    p.add_argument("--model", required=True, type=Path, help="vessel file (models/*.toml)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="length of the manoeuvre, s (default: the base scenario's)")
    p.add_argument("--seed", type=int, default=None, metavar="N",
                   help="first of the four candidate phase seeds (default: the base scenario's [excitation].seed)")
    p.add_argument("--base", type=Path, default=None, metavar="SCENARIO",
                   help="scenario with an [excitation] table to start from (default: rovctl's identification.toml)")
    p.set_defaults(func=run)


#: the share of the log the identification holds out for validation (identify's --holdout default)
HOLDOUT = 0.2


def _fmt(v) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{100 * v:.3g} %"


def write_scenario(base_path, base, designed, model_path, duration: float, capacity, out_dir) -> Path:
    """The base scenario file with the designed ``[excitation]`` amplitude and seed, the duration, the model and
    (generalised actuation) ``plant.tau_max`` = the thrusters' capacity, written to ``out_dir`` and loaded back
    (it must load as written) -> its path."""
    from ..io import dump_toml
    from ..mission.scenario import load_scenario, scenario_to_dict

    # the base resolved (every path absolute, every default filled in), so it loads from any folder
    raw = scenario_to_dict(base)
    raw.pop("extends", None)
    name = f"{base.name}_designed"
    raw.setdefault("scenario", {})
    raw["scenario"].update(name=name, duration=float(duration), model=str(Path(model_path).resolve()),
                           description=f"D-optimal multi-sine (rovctl excite) for {Path(model_path).name}; "
                                       f"from {Path(base_path).name}")
    if designed is not None:
        raw["excitation"] = {**raw.get("excitation", {}), "amplitude": [float(a) for a in designed.amplitude],
                             "seed": int(designed.seed)}
    if base.plant.actuation == "generalised":
        raw.setdefault("plant", {})["tau_max"] = [float(c) for c in capacity]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.toml"
    header = (f"# written by `rovctl excite --model {model_path} --duration {duration:g}` from {base_path}:\n"
              "# [excitation].amplitude and .seed maximise log det of the output-error Fisher information of θ\n"
              "# (excitation_design.json); plant.tau_max = the thrusters' per-DOF capacity, N and N·m\n")
    path.write_text(header + dump_toml(raw))
    load_scenario(path)
    return path


def run(args) -> int:
    import numpy as np

    from .. import load_model
    from ..errors import InputError
    from ..io import check_input_file, check_output_dir
    from ..mission.scenario import load_scenario
    from .survey import shipped_file

    # ---- every input checked before any work
    check_output_dir(args.out, "--out")
    check_input_file(args.model, "--model")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise InputError(f"must be a positive number of seconds, got {args.duration:g}", key="--duration")
    if args.seed is not None and args.seed < 0:
        raise InputError(f"must be an integer ≥ 0, got {args.seed}", key="--seed")
    base_path = args.base if args.base is not None else shipped_file(DEFAULT_BASE)
    check_input_file(base_path, "--base")
    base = load_scenario(base_path)  # unknown keys, bad values: InputError naming file and key
    if base.excitation is None:
        raise InputError("has no [excitation] table (the manoeuvre to design)", base_path, "excitation")
    model = load_model(args.model)
    duration = float(args.duration if args.duration is not None else base.duration)
    seed0 = int(args.seed if args.seed is not None else base.excitation.seed)

    from ..studies.excitation_design import NOISE_SIGMA, THRESHOLD, design_report, thruster_capacity

    cap = thruster_capacity(model.params)
    with tempfile.TemporaryDirectory() as tmp:  # the scenario this writes must load: checked before the design
        write_scenario(base_path, base, None, args.model, duration, cap, tmp)
    envelope = np.asarray(base.excitation.amplitude, float)
    eta0 = np.asarray(base.eta0, float)
    margin = 0.8
    out = design_report(model, base.excitation, eta0, duration, base.controller_dt, cap, envelope, holdout=HOLDOUT,
                        margin=margin, seeds=tuple(range(seed0, seed0 + 4)), progress=lambda s: print(s, flush=True))
    designed = out["schema"]

    scenario_path = write_scenario(base_path, base, designed, args.model, duration, cap, args.out)

    # ---- the report
    labels = {"schema": f"designed ({scenario_path.name})", "base": f"base ({Path(base_path).name}) as it is",
              "base_scaled": "base scaled into the bounds", "full": "designed, every A and phase free"}
    order = ["schema", "base", "base_scaled", "full"]
    names = list(model.theta_names)
    doc = {
        "model": str(args.model), "base": str(base_path), "scenario": str(scenario_path), "duration_s": duration,
        "log_dt_s": base.controller_dt, "fit_fraction": 1.0 - HOLDOUT,
        "noise_sigma": dict(zip(["x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r"],
                                NOISE_SIGMA.tolist())),
        "excitation_threshold": THRESHOLD,
        "frequencies_Hz": base.excitation.frequencies.tolist(),
        "envelope": envelope.tolist(), "tau_capacity": cap.tolist(), "tau_margin": margin,
        "definition": "expected relative standard error = sqrt(diag(F_f^-1)) of the scaled theta (scale |theta_nom|), "
                      "F the output-error Gauss-Newton information (node states eliminated) on the nominal reference "
                      "and its inverse-dynamics tau over the fit part of the log; excited = output_error._select",
        "designs": {},
    }
    for k in order:
        d = out[k]
        rel = d.rel_error
        worst = int(np.nanargmax(rel)) if np.isfinite(rel).any() else None
        doc["designs"][k] = {
            "label": labels[k],
            "amplitude_per_frequency": d.A.tolist(), "phase": d.phi.tolist(),
            "amplitude": None if d.amplitude is None else d.amplitude.tolist(), "seed": d.seed,
            "n_excited": int(d.excited.sum()),
            "worst_expected_error": None if worst is None else float(rel[worst]),
            "worst_parameter": None if worst is None else names[worst],
            "logdet_information": d.logdet,
            "peak_tau_over_capacity": (d.peak_tau / cap).tolist(),
            "peak_excursion": d.peak_excursion.tolist(),
            "solver": {kk: v for kk, v in d.solver.items() if kk != "initial"},
            "parameters": {n: {"excited": bool(e), "expected_rel_error": None if not np.isfinite(r) else float(r),
                               "reason": why}
                           for n, e, r, why in zip(names, d.excited, rel, d.reasons)},
        }
    (args.out / "excitation_design.json").write_text(json.dumps(doc, indent=1))

    # short column headings (the labels, whole, in the legend under the table and in the report)
    heads = {"schema": "designed", "base": "base", "base_scaled": "base scaled", "full": "designed, all free"}
    print(f"{'parameter':<12}" + "".join(f"{heads[k]:>32}" for k in order))
    for j, n in enumerate(names):
        print(f"{n:<12}" + "".join(f"{_fmt(out[k].rel_error[j]):>32}" for k in order))
    print(f"{'excited':<12}" + "".join(f"{int(out[k].excited.sum()):>29} / {len(names)}"[-32:] for k in order))
    print(f"{'worst':<12}" + "".join(f"{_fmt(np.nanmax(out[k].rel_error)):>32}" for k in order))
    print(f"{'peak τ/cap':<12}" + "".join(f"{np.max(out[k].peak_tau / cap):>32.3g}" for k in order))
    for k in order:
        print(f"{heads[k]}: {labels[k]}")
    print(f"scenario: {scenario_path}")
    print(f"report: {args.out / 'excitation_design.json'}")
    return 0
