"""``rovctl allocate``: thruster forces and rpm for one τ or a CSV of τ."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from .thrusters import parse_vector


def register(sub, summary: str) -> None:
    from ..control.allocation import METHODS

    p = sub.add_parser(
        "allocate",
        help=summary,
        description="Allocate one generalised force τ = X,Y,Z,K,M,N (N, N·m, body frame) or a CSV of them "
        "(columns tau_X … tau_N) to thruster forces u (N) and shaft speeds (rpm). Prints a table, JSON "
        "(--json) or writes OUT.csv (--out): one row per demand with u_<thruster>, rpm_<thruster>, the "
        "achieved and the unallocated τ and the saturation flags.",
    )
    p.add_argument("--model", required=True, type=Path, help="vessel file (models/*.toml)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--tau", metavar="X,Y,Z,K,M,N",
                     help="one demand; write --tau=-100,0,... when the first value is negative")
    src.add_argument("--tau-csv", type=Path, metavar="IN.csv", help="CSV with columns tau_X … tau_N")
    p.add_argument("--method", default="qp", help=f"allocation method: {', '.join(METHODS)} (default qp)")
    p.add_argument("--failed", default="", metavar="NAME[,NAME]", help="failed thrusters (force 0)")
    p.add_argument("--mapping", default="", metavar="NAME=OTHER[,...]",
                   help="use OTHER's rpm mapping for NAME (the thesis's sea-trial bug: lateral=port)")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="print JSON")
    out.add_argument("--out", type=Path, metavar="OUT.csv", help="write a CSV")
    p.set_defaults(func=run)


def _parse_mapping(text: str) -> dict:
    out = {}
    for item in [s.strip() for s in text.split(",") if s.strip()]:
        if "=" not in item:
            raise InputError(f"expected NAME=OTHER, got {item!r}", key="--mapping")
        k, v = (s.strip() for s in item.split("=", 1))
        out[k] = v
    return out


def run(args) -> int:
    from .. import load_vessel
    from ..control.allocation import (METHODS, allocation_document, allocation_table, make_allocator,
                                     read_demands)
    from ..io import check_input_file, check_output_file, to_jsonable, write_csv

    if args.out is not None:
        check_output_file(args.out, "--out")  # before any work
    if args.tau_csv is not None:
        check_input_file(args.tau_csv, "--tau-csv")
    params = load_vessel(args.model)
    if args.method not in METHODS:
        raise InputError(f"unknown method {args.method!r} (use {', '.join(METHODS)})", key="--method")
    failed = [s.strip() for s in args.failed.split(",") if s.strip()]
    for name in failed:
        if name not in params.thruster_names:
            raise InputError(f"unknown thruster {name!r}; the model has {', '.join(params.thruster_names)}",
                             key="--failed")
    mapping = _parse_mapping(args.mapping)
    for k, v in mapping.items():
        for name in (k, v):
            if name not in params.thruster_names:
                raise InputError(f"unknown thruster {name!r}; the model has {', '.join(params.thruster_names)}",
                                 key="--mapping")
    alloc = make_allocator(params, args.method, failed=failed, mapping=mapping or None)
    single = args.tau is not None
    taus = parse_vector(args.tau, 6, "--tau")[None, :] if single else read_demands(args.tau_csv)
    results = [alloc.allocate(t) for t in taus]
    names = list(alloc.thruster_names)
    if args.out is not None:
        cols, rows = allocation_table(results, names)
        write_csv(args.out, cols, rows)
        print(f"{args.out}: {len(rows)} allocations ({alloc.method})")
        return 0
    if args.json:
        doc = allocation_document(results, names, alloc.method, single)
        print(json.dumps(to_jsonable(doc), indent=2))
        return 0
    for r in results:
        print(f"τ demand     = {np.array2string(r.tau_demand, precision=3, suppress_small=True)}")
        for i, n in enumerate(names):
            flag = "  saturated" if r.saturated[i] else ""
            print(f"  {n:<12} u = {r.u[i]:9.3f} N   {r.rpm[i]:8.1f} rpm{flag}")
        print(f"τ achieved   = {np.array2string(r.tau_achieved, precision=3, suppress_small=True)}")
        print(f"unallocated  = {np.array2string(r.tau_unallocated, precision=3, suppress_small=True)}"
              + ("   (QP failed: pseudo-inverse fallback)" if r.fallback else "")
              + ("   (far beyond the thrusters' reach: saturated along the demand)" if r.beyond_reach else ""))
    return 0
