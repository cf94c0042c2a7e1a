"""``rovctl identify``: estimate θ from a log, by equation error (regularised least squares on the regressor Φ,
the default) or by output error (multiple shooting of the model's own RK4, initialised by the former)."""

from __future__ import annotations

from pathlib import Path


def register(sub, summary: str) -> None:
    p = sub.add_parser(
        "identify",
        help=summary,
        description="Estimate θ by ridge-regularised least squares on the regressor Φ (τ = Φ(η, ν, ν̇) θ) with "
        "smoothed derivatives (--method equation-error, the default), or by output error: the model's own RK4 "
        "simulation fitted to the logged states by multiple shooting, started from the equation-error estimate "
        "(--method output-error; docs/identification.md); parameters the log does not excite keep the model "
        "file's values. Writes "
        "DIR/model.toml (the vessel file with the identified values), DIR/identification.json (per θ: "
        "estimate, std_error, relative_change, excited; holdout_nrmse per logged state; replay: the whole log "
        "replayed as `rovctl replay` does, at the identified and the nominal θ, NRMSE per logged state; the "
        "method) and DIR/identification.png (free simulation over logged motion on the hold-out).",
    )
    p.add_argument("log", type=Path, metavar="LOG.csv", help="log: t, tau_X…tau_N or rpm_<thruster>, states")
    p.add_argument("--model", required=True, type=Path, help="vessel file (models/*.toml): nominal θ")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--holdout", type=float, default=0.2, metavar="FRACTION",
                   help="fraction of the log at its end kept for validation (default 0.2)")
    p.add_argument("--form", default="thesis", choices=["thesis", "extended"], help="model form")
    p.add_argument("--window", type=float, default=1.0, metavar="SECONDS",
                   help="smoothing window for the derivatives, s (default 1.0; wider for noisy logs)")
    p.add_argument("--polyorder", type=int, default=3, help="order of the local polynomial (default 3)")
    p.add_argument("--regularisation", type=float, default=1e-6,
                   help="ridge weight λ towards the nominal θ, per row (default 1e-6)")
    p.add_argument("--excitation-threshold", type=float, default=0.05,
                   help="largest relative standard error of an estimated parameter (default 0.05)")
    p.add_argument("--input", default="auto", choices=["auto", "tau", "rpm"], help="which input columns to use")
    p.add_argument("--method", default="equation-error", choices=["equation-error", "output-error"],
                   help="estimator (default equation-error; output-error starts from it)")
    p.add_argument("--segment", type=int, default=10, metavar="SAMPLES",
                   help="output error: samples per shooting segment (default 10)")
    p.add_argument("--max-step", type=float, default=0.05, metavar="SECONDS",
                   help="output error: largest RK4 substep, s (default 0.05)")
    p.add_argument("--no-replay", action="store_true",
                   help="skip the replay validation (the whole log replayed at the identified and the nominal θ)")
    p.add_argument("--replay-horizon", type=float, default=1.0, metavar="SECONDS",
                   help="replay validation: k-step-ahead horizon, s (default 1; 0: none; needs all 12 states logged)")
    p.add_argument("--replay-reset-every", type=float, default=10.0, metavar="SECONDS",
                   help="replay validation: re-initialise from the log every S s (default 10; 0: none; needs all "
                   "12 states logged)")
    p.add_argument("--replay-max-step", type=float, default=0.01, metavar="SECONDS",
                   help="replay validation: largest RK4 substep, s (default 0.01, as rovctl replay)")
    p.set_defaults(func=run)


def identify(*args, **kwargs):
    """:func:`rovctl.studies.identify.identify`, imported when the command runs."""
    from ..studies.identify import identify as estimate

    return estimate(*args, **kwargs)


def run(args) -> int:
    from .. import load_model
    from ..errors import InputError
    from ..io import check_input_file, check_output_dir, read_csv_table
    from ..studies.identify import check_replay_options, identification_header, vessel_document, write_identification

    check_output_dir(args.out, "--out")  # before any work
    check_input_file(args.log)
    check_replay_options(args.replay_horizon, args.replay_reset_every, args.replay_max_step)
    if args.method == "output-error" and args.segment < 1:
        raise InputError(f"must be an integer ≥ 1, got {args.segment}", key="--segment")
    model = load_model(args.model, args.form)
    # the vessel file with its `extends` chain resolved: the identified model.toml stands alone
    document = vessel_document(args.model)
    columns, data = read_csv_table(args.log)
    options = dict(holdout=args.holdout, regularisation=args.regularisation, window=args.window,
                   polyorder=args.polyorder, excitation_threshold=args.excitation_threshold, inputs=args.input,
                   source=str(args.log), replay=not args.no_replay, replay_horizon=args.replay_horizon,
                   replay_reset_every=args.replay_reset_every, replay_max_step=args.replay_max_step)
    if args.method == "output-error":
        from ..studies.output_error import identify_output_error

        result = identify_output_error(columns, data, model, segment=args.segment, max_step=args.max_step, **options)
    else:
        result = identify(columns, data, model, **options)
    fixed = [n for n, e in zip(result.names, result.excited) if not e]
    header = identification_header(result, args.log, args.model)
    paths = write_identification(result, args.out, model, document, header)
    consistency = result.settings.get("consistency")
    if consistency is not None and not consistency["consistent"]:
        print("warning: the output-error residuals are not consistent with the log's noise (identification.json, "
              "method.consistency): the model does not explain the log down to its noise")
    print(f"estimated {len(result.names) - len(fixed)} of {len(result.names)} parameters; "
          f"not excited: {', '.join(fixed) or 'none'}")
    print("holdout NRMSE: " + ", ".join(f"{k} {v:.3g}" for k, v in result.holdout_nrmse.items()))
    if result.settings.get("holdout_diverged_at_s") is not None:
        print(f"the free simulation of the identified model diverged at t = "
              f"{result.settings['holdout_diverged_at_s']:.6g} s of the hold-out (NRMSE null)")
    if result.replay:
        nr = result.replay["nrmse"]
        kind = next((k for k in ("k_step_ahead", "free_run") if nr["identified"][k] is not None), "free_run")
        what = (f"{result.replay['settings']['horizon_s']:g} s ahead" if kind == "k_step_ahead" else "free run")
        print(f"replay NRMSE ({what}), identified / nominal: " + ", ".join(
            f"{s} {v:.3g} / {nr['nominal'][kind].get(s, float('nan')):.3g}" for s, v in nr["identified"][kind].items()))
    for k, v in paths.items():
        print(f"{k}: {v}")
    return 0
