"""Command handlers behind the CLI: each takes the parsed arguments and returns the exit code.

A thin layer over the Python API (:mod:`adaptive_wear.api`): ``cycle``, ``run`` and
``sweep`` call ``aw.cycle``, ``aw.run`` and ``aw.sweep`` and print their result objects'
summaries (``check`` in :mod:`adaptive_wear.cli` calls ``aw.check``); ``corroborate``
calls ``aw.corroborate`` and prints its study (``adaptive_wear.corroborate.print_study``).

Bad input raises ``InputError`` (the CLI prints it and exits 2); everything else that goes
wrong is an internal failure (exit 1). A run the solver stopped (``summary.json`` has
``complete = false`` and a ``failure``) prints its stop reason and exits 1: the run did
not complete. A wear-through stop is a complete run (exit 0).
"""

from __future__ import annotations

import sys

from adaptive_wear import api


def cycle(args) -> int:
    from adaptive_wear.run import rates_table

    case = api.load_case(args.case)
    result = api.cycle(case, out=args.out, force=bool(getattr(args, "force", False)))
    summary = result.summary
    c = summary["cycle"]
    k = c["kinematics"]
    print(f"case {case.name}: one cycle, {summary['nodes']['articular']} articular nodes")
    print(
        f"  peak pressure {c['peak_pressure_MPa']:.1f} MPa, max contact area "
        f"{c['max_contact_area_mm2']:.0f} mm^2, medial share {c['medial_load_share']:.2f}, "
        f"max residual {c['max_equilibrium_residual']:.1e}"
    )
    print(
        f"  AP {k['ap_min_mm']:.2f}..{k['ap_max_mm']:.2f} mm, IE {k['ie_min_deg']:.2f}.."
        f"{k['ie_max_deg']:.2f} deg, SI {k['si_min_mm']:.3f}..{k['si_max_mm']:.3f} mm, "
        f"VV {k['vv_min_deg']:.2f}..{k['vv_max_deg']:.2f} deg"
    )
    q = summary["plausibility"]  # issue 11
    print(
        f"  medial/lateral {q['medial_load_share']:.2f}/{1 - q['medial_load_share']:.2f}, spine "
        f"{q['spine_load_share']:.2f}, SI travel {q['si_travel_mm']:.2f} mm, mean pressure "
        f"{q['mean_pressure_MPa']:.1f} MPa, area at peak load "
        f"{q['contact_area_at_peak_load_mm2']:.0f} mm^2"
    )
    for w in q["warnings"]:
        print(f"warning: {w}")
    print(f"wear rates (chosen law: {summary['law']}):")
    print(rates_table(summary["wear_rates"]))
    print(f"wrote {summary['output_folder']} in {summary['runtime_s']:.1f} s")
    return 0


def run(args) -> int:
    from adaptive_wear.cli import demo_case_path

    path = args.case if args.case is not None else demo_case_path()
    case = api.load_case(path)
    # a stopped run is printed below and exits 1; the API would raise ConvergenceError
    result = api.run(
        case,
        out=args.out,
        cycles=args.cycles,
        block=args.block,
        law=args.law or None,
        resume=args.resume,
        force=bool(getattr(args, "force", False)),
        raise_on_failure=False,
    )
    case = result.case
    summary = result.summary
    t = summary["totals"]
    if t is not None:
        print(
            f"case {case.name}: {summary['stages']} stages, {t['cycles'] / 1e6:.3g} Mc, law "
            f"{summary['law']}: volume loss {t['volume_loss_mm3']:.2f} mm^3 "
            f"({t['mass_loss_mg']:.2f} mg), max depth {t['max_wear_depth_mm']:.3f} mm, "
            f"volume check {100 * t['max_volume_check_rel_error']:.2f} %"
        )
    else:
        print(f"case {case.name}: no stage completed, law {summary['law']}")
    if summary["stop_reason"]:
        print(f"stopped: {summary['stop_reason']}", file=sys.stderr)
    print(f"wrote {summary['output_folder']} in {summary['runtime_s']:.1f} s")
    if summary.get("failure"):
        print(
            "the run did not complete; the completed stages and the checkpoint are kept "
            "(--resume tries the failed stage again)",
            file=sys.stderr,
        )
        return 1
    return 0


def corroborate(args) -> int:
    """``adaptive-wear corroborate`` through ``aw.corroborate``: a line per finished case on
    stderr, then the study's summary; 0 when every case ran for every law, 1 when any case
    or law failed (the study still completes and writes everything; the failures are the
    last lines printed)."""
    from adaptive_wear.corroborate import print_study
    from adaptive_wear.errors import InputError

    workers = getattr(args, "workers", None)
    # named by its command-line option (aw.corroborate names the keyword)
    if workers is not None and workers < 1:
        raise InputError(f"corroborate: --workers must be >= 1, got {workers}")
    long_term = bool(getattr(args, "run", False))
    result = api.corroborate(
        args.cases,
        out=args.out,
        laws=args.law,
        workers=workers,
        long_term=long_term,
        holdout=list(getattr(args, "holdout", None) or ()),
        force=bool(getattr(args, "force", False)),
        progress=True,
        case_meshes=bool(getattr(args, "case_meshes", False)),
    )
    return print_study(result.study, long_term=long_term)


def sweep(args) -> int:
    """``adaptive-wear sweep`` through ``aw.sweep``: 0 when at least one sample succeeded."""
    import numpy as np

    from adaptive_wear.errors import InputError
    from adaptive_wear.sweep import build_plan, check_scheduler_address

    # refusals named by their command-line option, before anything runs
    if getattr(args, "retry_failed", False) and not getattr(args, "resume", False):
        raise InputError("--retry-failed needs --resume", key="--retry-failed")
    if getattr(args, "scheduler", None) is not None:
        check_scheduler_address(args.scheduler)
    case = api.load_case(args.case)
    vary = list(getattr(args, "vary", None) or [])
    options = {
        "samples": getattr(args, "samples", None),
        "seed": getattr(args, "seed", None),
        "mode": getattr(args, "mode", None),
    }
    # the plan is printed before the samples run (aw.sweep builds the same plan again:
    # it is a pure function of the case and the options)
    plan = build_plan(case, vary=vary, **options)
    for note in plan.notes:
        print(f"note: {note}", file=sys.stderr)
    print(
        f"sweep {case.name}: {plan.samples} samples ({plan.design} design, seed {plan.seed}, "
        f"mode {plan.mode}) varying {', '.join(plan.keys)}"
    )
    result = api.sweep(
        case,
        out=getattr(args, "out", None),
        vary=vary,
        workers=getattr(args, "workers", None),
        scheduler=getattr(args, "scheduler", None),
        law=getattr(args, "law", None),
        resume=bool(getattr(args, "resume", False)),
        retry_failed=bool(getattr(args, "retry_failed", False)),
        force=bool(getattr(args, "force", False)),
        **options,
    )
    s = result.summary
    print(
        f"  {s['ok']} ok, {s['failed']} failed ({s['computed']} run, {s['skipped']} from the "
        f"journal) on {s['backend']} in {s['runtime_s']:.1f} s"
    )
    for e in s["first_errors"][:3]:
        print(f"  sample {e['sample']} failed: {e['error']}", file=sys.stderr)
    st = s["statistics"].get(f"{s['law']}_mm3_per_Mc")
    if st and st["n"]:
        sd = f" sd {st['sd']:.4g}" if st["sd"] is not None else ""
        print(
            f"  {s['law']} wear rate: mean {st['mean']:.4g}{sd} mm^3/Mc, 5/50/95 % "
            f"{st['p05']:.4g} / {st['p50']:.4g} / {st['p95']:.4g}"
        )
        corr = s["sensitivity"].get(s["law"], {})
        ranked = sorted(
            ((k, v) for k, v in corr.items() if np.isfinite(v)), key=lambda kv: -abs(kv[1])
        )
        if ranked:
            print("  rank correlation: " + ", ".join(f"{k} {v:+.2f}" for k, v in ranked[:5]))
    print(f"wrote {result.folder}")
    return 0 if s["ok"] else 1
