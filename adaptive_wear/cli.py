"""Command line: ``adaptive-wear check | cycle | run | corroborate | sweep`` (DESIGN.md 6).

Exit status: 0 on success, 2 on bad input (one line ``error: <file>: <key>: <message>`` on
stderr, no traceback), 1 on an internal failure (a short message; the traceback with
``--debug``).

``check`` is implemented here. The other subcommands are parsed here and dispatched to
``adaptive_wear.commands.<name>(args) -> int``, imported when needed.
"""

from __future__ import annotations

import argparse
import contextlib as _contextlib
import importlib
import math
import os
import signal
import sys
import traceback
from pathlib import Path

from adaptive_wear.errors import InputError

__all__ = ["main", "build_parser", "demo_case_path", "check"]


def demo_case_path() -> Path:
    """The built-in demo case: ``cases/demo.toml`` of the repository, else a packaged copy."""
    here = Path(__file__).resolve()
    candidates = [here.parents[1] / "cases" / "demo.toml", here.parent / "data" / "demo.toml"]
    for c in candidates:
        if c.is_file():
            return c
    raise InputError(
        "the built-in demo case was not found (looked for "
        + ", ".join(str(c) for c in candidates)
        + "); give a case file"
    )


def _positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not x > 0:
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return x


def _cycles(text: str) -> float:
    """A number of cycles (--cycles, --block): finite, at least 1 and at most MAX_CYCLES."""
    from adaptive_wear.case import MAX_CYCLES

    x = _positive_float(text)
    if not (math.isfinite(x) and 1.0 <= x <= MAX_CYCLES):
        raise argparse.ArgumentTypeError(
            f"must be a number of cycles from 1 to {MAX_CYCLES:g}: {text!r}"
        )
    return x


def _samples(text: str) -> int:
    from adaptive_wear.case import MAX_SAMPLES

    x = _positive_int(text)
    if x > MAX_SAMPLES:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_SAMPLES}: {text!r}")
    return x


#: More local worker processes than this only exhausts memory (each holds a model).
MAX_WORKERS = 256


def _workers(text: str) -> int:
    x = _positive_int(text)
    if x > MAX_WORKERS:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_WORKERS}: {text!r}")
    return x


def _law_name(text: str) -> str:
    """A wear law name (--law): one of the case schema's laws."""
    from adaptive_wear.case import WEAR_LAWS

    name = text.strip()
    if name not in WEAR_LAWS:
        shown = f"unknown law {text!r}" if name else "empty law name"
        raise argparse.ArgumentTypeError(f"{shown} (allowed: {', '.join(WEAR_LAWS)})")
    return name


def _positive_int(text: str) -> int:
    try:
        x = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if x < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1: {text!r}")
    return x


def _out_dir(text: str) -> Path:
    # Path("") is "." (the current folder): an empty --out is a mistake, not a folder
    if not text.strip():
        raise argparse.ArgumentTypeError("empty folder name")
    return Path(text)


def _key_dist(text: str) -> tuple[str, str]:
    key, sep, dist = text.partition("=")
    if not sep or not key.strip() or not dist.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=DIST, got {text!r}")
    return key.strip(), dist.strip()


# ---------------------------------------------------------------------------------------
# allowed values, generated from the registries (issue 14: --help lists them, never drifts)
# ---------------------------------------------------------------------------------------
def _schema_key(dotted: str):
    """The case schema's ``Key`` of a dotted name (its choices and default)."""
    from adaptive_wear.case import SCHEMA

    node = SCHEMA
    for part in dotted.split("."):
        node = node.keys[part]
    return node


def allowed_values() -> list[dict]:
    """The lists ``--help`` shows: ``{"title", "key", "default", "items": [(name, note)]}``
    each, read from the registries (the law registry and the case schema's choices)."""
    from adaptive_wear import case as schema
    from adaptive_wear.cross_shear import CROSS_SHEAR_METHODS, DEFAULT_MEASURE
    from adaptive_wear.wear_laws import LAWS

    def choices(dotted):
        k = _schema_key(dotted)
        return list(k.choices), k.default

    laws, law_default = choices("wear.law")
    law_notes = {name: "" for name in laws}
    for name in laws:
        if name in LAWS and LAWS[name].uses_cross_shear:
            law_notes[name] = f"cross-shear {LAWS[name].uses_cross_shear}"
    law_notes.update(contact_area="table of wear.contact_area", table="table of wear.table")
    presets, preset_default = choices("simulator.restraint.preset")
    aliases = getattr(schema, "RESTRAINT_ALIASES", {})
    controls, control_default = choices("simulator.control")
    profiles = schema.BUILTIN_PROFILES
    modes, mode_default = choices("sweep.mode")
    users = {
        m: [n for n, law in LAWS.items() if law.uses_cross_shear == m] for m in CROSS_SHEAR_METHODS
    }
    return [
        {
            "title": "wear laws",
            "key": "wear.law, --law",
            "default": law_default,
            "items": [(n, law_notes[n]) for n in laws],
        },
        {
            "title": "restraint presets",
            "key": "simulator.restraint.preset, force control",
            "default": preset_default,
            "items": [(n, f"= {aliases[n]}" if n in aliases else "") for n in presets],
        },
        {
            "title": "built-in profiles",
            "key": "simulator.profile, or a CSV file",
            "default": "by control",
            "items": [(n, f"{c} control (its default)") for n, c in profiles.items()],
        },
        {
            "title": "control modes",
            "key": "simulator.control",
            "default": control_default,
            "items": [(n, "") for n in controls],
        },
        {
            "title": "cross-shear measures",
            "key": "each law's own; cross_shear.py",
            "default": DEFAULT_MEASURE,
            "items": [
                (m, "used by " + ", ".join(users[m]) if users[m] else "")
                for m in CROSS_SHEAR_METHODS
            ],
        },
        {
            "title": "sweep modes",
            "key": "sweep.mode, --mode",
            "default": mode_default,
            "items": [(n, "") for n in modes],
        },
    ]


def _allowed_text() -> str:
    """The epilog of every subcommand: one value a line, its note after it."""
    lines = ["allowed values (from the registries; defaults as a case gets them):"]
    for entry in allowed_values():
        lines.append(f"  {entry['title']} ({entry['key']}; default {entry['default']}):")
        width = max(len(n) for n, _ in entry["items"])
        lines += [f"    {n:<{width}}  {note}".rstrip() for n, note in entry["items"]]
    return "\n".join(lines)


def _law_names_text() -> str:
    from adaptive_wear.case import WEAR_LAWS

    return ", ".join(WEAR_LAWS)


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as InputError (exit 2, one line)."""

    def error(self, message):
        raise InputError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    from adaptive_wear import __version__

    p = _Parser(
        prog="adaptive-wear",
        description="Adaptive long-term wear prediction for knee replacement inserts.",
    )
    p.add_argument("--version", action="version", version=f"adaptive-wear {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    epilog = _allowed_text()

    def add(name, help_):
        sp = sub.add_parser(
            name,
            help=help_,
            description=help_,
            epilog=epilog,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        sp.add_argument("--debug", action="store_true", default=argparse.SUPPRESS)
        if name != "check":
            sp.add_argument(
                "--force", action="store_true",
                help="write into a folder that holds another job's results (they are replaced)",
            )  # fmt: skip
        return sp

    sp = add("check", "validate a case and its geometry, print a summary")
    sp.add_argument("case", type=Path, metavar="CASE")
    sp.add_argument(
        "--json", action="store_true",
        help="print one JSON object (geometry, orientation, flexion axis, seating, warnings)",
    )  # fmt: skip

    sp = add("cycle", "one gait cycle: kinematics, contact, wear rate of every law")
    sp.add_argument("case", type=Path, metavar="CASE")
    sp.add_argument(
        "--out", type=_out_dir, metavar="D",
        help="output folder (default: cycle/ in the run's default folder of the case)",
    )  # fmt: skip

    sp = add("run", "adaptive long-term wear run (default case: the built-in demo)")
    sp.add_argument("case", type=Path, metavar="CASE", nargs="?", default=None)
    sp.add_argument(
        "--out", type=_out_dir, metavar="D",
        help="output folder (default: output.directory of the case, else outputs/<case name>)",
    )  # fmt: skip
    sp.add_argument(
        "--cycles", type=_cycles, metavar="N",
        help=f"total cycles (default: adaptive.cycles of the case, {_default('adaptive.cycles')})",
    )  # fmt: skip
    sp.add_argument(
        "--block", type=_cycles, metavar="N",
        help="cycles per block (default: adaptive.block or adaptive.blocks of the case, "
        f"{_default('adaptive.block')})",
    )  # fmt: skip
    sp.add_argument(
        "--law", type=_law_name, metavar="NAME",
        help=f"wear law: {_law_names_text()} (default: wear.law of the case, "
        f"{_default('wear.law')})",
    )  # fmt: skip
    sp.add_argument("--resume", action="store_true", help="resume from the last stage")

    sp = add("corroborate", "predictive power of every law over many cases")
    sp.add_argument("cases", type=Path, metavar="CASES", nargs="+")
    sp.add_argument(
        "--out", type=_out_dir, metavar="D",
        help=f"output folder (default: {_corroboration_out()})",
    )  # fmt: skip
    sp.add_argument(
        "--law", type=_law_name, metavar="NAME", action="append",
        help=f"wear law(s) to report, repeatable: {_law_names_text()} (default: every law)",
    )  # fmt: skip
    sp.add_argument(
        "--workers", type=_workers, metavar="N",
        help="local worker processes (default: the number of CPUs)",
    )  # fmt: skip
    sp.add_argument(
        "--run", action="store_true", help="a long-term adaptive run per case, not one cycle"
    )
    sp.add_argument(
        "--holdout", metavar="CASE", nargs="+", default=[],
        help="case names (or file stems) left out of the fits and predicted by the constant "
        "fitted on the rest (holdout.csv)",
    )  # fmt: skip
    sp.add_argument(
        "--case-meshes", action="store_true",
        help="also write each case's stage_000.vtp and stage_000.vtu under cases/<name>/ "
        "(one-cycle mode; --run writes its stages anyway)",
    )  # fmt: skip

    sp = add("sweep", "probabilistic / design-of-experiment study of one case")
    sp.add_argument("case", type=Path, metavar="CASE")
    sp.add_argument(
        "--samples", type=_samples, metavar="N", default=None,
        help="number of samples (default: sweep.samples of the case; a full-factorial "
        "design has one sample per combination)",
    )  # fmt: skip
    sp.add_argument(
        "--seed", type=int, metavar="S", default=None,
        help="random seed (default: sweep.seed of the case)",
    )  # fmt: skip
    sp.add_argument(
        "--vary", type=_key_dist, metavar="KEY=DIST", action="append", default=[],
        help="distribution of a case key, e.g. simulator.friction=uniform(0.02,0.06)",
    )  # fmt: skip
    sp.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler address")
    sp.add_argument(
        "--workers", type=_workers, metavar="N",
        help="local worker processes (default: the number of CPUs; 1 runs in-process)",
    )  # fmt: skip
    sp.add_argument(
        "--out", type=_out_dir, metavar="D",
        help="output folder (default: sweep/ in the run's default folder of the case)",
    )  # fmt: skip
    modes = _schema_key("sweep.mode").choices
    sp.add_argument(
        "--mode", choices=modes, default=None,
        help=f"each sample is one cycle or a long-term run: {', '.join(modes)} (default: "
        f"sweep.mode of the case, {_default('sweep.mode')})",
    )  # fmt: skip
    sp.add_argument(
        "--resume", action="store_true",
        help="skip the samples already finished in the output folder's journal",
    )  # fmt: skip
    sp.add_argument(
        "--retry-failed", action="store_true",
        help="with --resume, also rerun the samples recorded as failed",
    )  # fmt: skip
    sp.add_argument(
        "--law", type=_law_name, metavar="NAME",
        help=f"law of the histogram and tornado plot: {_law_names_text()} (default: wear.law "
        f"of the case, {_default('wear.law')})",
    )  # fmt: skip
    return p


def _default(dotted: str) -> str:
    """The schema default of a case key as --help shows it (``5e+06``, ``aab``)."""
    value = _schema_key(dotted).default
    return f"{value:g}" if isinstance(value, float) else str(value)


def _corroboration_out() -> str:
    from adaptive_wear.corroborate import DEFAULT_OUT

    return str(DEFAULT_OUT)


# ---------------------------------------------------------------------------------------
def check(args) -> int:
    """Validate a case and its geometry and print a summary (``aw.check``)."""
    from adaptive_wear import api
    from adaptive_wear.geometry import summarize
    from adaptive_wear.profiles import get_profile

    result = api.check(args.case)  # the profile and the geometry, as InputError when bad
    case, geometry = result.case, result.geometry
    if getattr(args, "json", False):
        import json

        print(json.dumps({**result.summary, "ok": True}, indent=2, allow_nan=False))
        return 0
    sim = case.section("simulator")
    profile = get_profile(sim["profile"], sim["control"])
    print(f"case {case.name!r}: {case.path}")
    if case.description:
        print(f"  {case.description}")
    print(summarize(geometry))
    print(_case_summary(case, profile))
    print("check: ok")
    return 0


def _case_summary(case, profile) -> str:
    m, s, w, a = (case.section(k) for k in ("material", "simulator", "wear", "adaptive"))
    E, nu = m["elastic_modulus_MPa"], m["poisson_ratio"]
    K = E * (1 - nu) / ((1 + nu) * (1 - 2 * nu))
    lines = [
        f"material: E {E:g} MPa, nu {nu:g} (K {K:.0f} MPa), {m['contact_law']} contact law"
        + (f", thickness {m['thickness_mm']:g} mm" if "thickness_mm" in m else ""),
        f"simulator: {s['control']} control, {s['steps_per_cycle']} steps per cycle, "
        f"friction {s['friction']:g}, load offset {s['load_offset_ml_mm']:g} mm medial, "
        f"ML {s['ml']}, {s['bearing']} bearing, period {s['cycle_period_s']:g} s, "
        f"load x{s['load_scale']:g}, kinematics x{s['kinematics_scale']:g}",
        f"profile: {profile.summary()}",
    ]
    if s["control"] == "force" and "ligaments" in s:
        lig = s["ligaments"]  # virtual ligaments instead of springs (docs/simulator.md)
        lines.append(
            "restraint: virtual ligaments (Lenhart 2015 bundles), removed: "
            f"{', '.join(lig['remove']) or 'none'}, scaled: {lig['scale'] or 'none'}"
        )
    elif s["control"] == "force":
        r = s["restraint"]
        lines.append(
            f"restraint: AP {r['ap_stiffness_N_per_mm']:g} N/mm (dead zone "
            f"{r['ap_dead_zone_mm']:g} mm), IE {r['ie_stiffness_Nmm_per_deg']:g} N.mm/deg "
            f"(dead zone {r['ie_dead_zone_deg']:g} deg)"
        )
    if profile.approximate:
        lines.append(f"  note: {profile.description}")
    lines.append(
        f"wear: law {w['law']}, {w['constant_set']} constants"
        + (f", overrides {w['constants']}" if w["constants"] else "")
        + f", density {w['density_mg_per_mm3']:g} mg/mm^3"
    )
    sched = (
        f"schedule of {len(a['blocks'])} blocks" if "blocks" in a else f"blocks of {a['block']:g}"
    )
    extra = (
        f", depth increment <= {a['max_depth_increment_mm']:g} mm"
        if "max_depth_increment_mm" in a
        else ""
    )
    lines.append(
        f"adaptive: {a['cycles']:g} cycles, {sched}{extra}, wear-through below "
        f"{a['min_thickness_mm']:g} mm, move along {a['move_direction']}"
    )
    ex = case.section("experiment")
    if ex:
        lines.append("experiment: " + ", ".join(f"{k}={v}" for k, v in ex.items()))
    return "\n".join(lines)


def _dispatch(name: str, args) -> int:
    try:
        commands = importlib.import_module("adaptive_wear.commands")
    except ModuleNotFoundError as e:
        if e.name != "adaptive_wear.commands":
            raise
        print(f"adaptive-wear {name}: not implemented yet", file=sys.stderr)
        return 1
    fn = getattr(commands, name, None)
    if fn is None:
        print(f"adaptive-wear {name}: not implemented yet", file=sys.stderr)
        return 1
    return int(fn(args) or 0)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every job stops the same clean way."""


def _on_sigterm(signum, frame):
    raise Terminated()


def _sigterm_default_in_child():
    # a forked pool worker ends on SIGTERM as before (its parent handles the stop)
    if signal.getsignal(signal.SIGTERM) is _on_sigterm:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_sigterm_default_in_child)


def main(argv=None) -> int:
    """Entry point; returns the exit status (130 after Ctrl-C, 143 after SIGTERM)."""
    previous = None
    with _contextlib.suppress(ValueError):  # only the main thread may set handlers
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return _main(argv)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


@_contextlib.contextmanager
def _quiet_numerics(debug: bool):
    """Numpy floating-point warnings and library warnings do not reach the user of the CLI
    (nor its worker processes, through PYTHONWARNINGS); ``--debug`` shows them. The library
    API is untouched: code and tests that call it directly see every warning."""
    if debug:
        yield
        return
    import os
    import warnings

    import numpy as np

    saved = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = "ignore"
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            yield
    finally:
        if saved is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = saved


def _main(argv) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    with _quiet_numerics(debug):
        return _main_quiet(argv, debug)


def _main_quiet(argv, debug) -> int:
    try:
        args = build_parser().parse_args(argv)
        debug = debug or getattr(args, "debug", False)
        if args.command == "check":
            return check(args)
        if args.command == "run" and args.case is None:
            args.case = demo_case_path()
        return _dispatch(args.command, args)
    except InputError as e:
        print(f"error: {e.format()}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        # the last complete stage and its checkpoint stay: --resume continues from there
        term = isinstance(e, Terminated)
        print("terminated" if term else "interrupted", file=sys.stderr)
        return 143 if term else 130
    except SystemExit as e:  # --help / --version
        return int(e.code or 0) if not isinstance(e.code, str) else 1
    except Exception as e:  # noqa: BLE001 - the CLI boundary
        if debug:
            traceback.print_exc()
        msg = str(e).splitlines()[0] if str(e) else ""
        print(
            f"internal error: {type(e).__name__}: {msg}"
            + ("" if debug else " (run with --debug for the traceback)"),
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
