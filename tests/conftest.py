"""Shared helpers of the job tests: coarse versions of the demo cases, written to TOML.

The shipped cases use 1 mm meshes and 100 steps per cycle; the job tests use coarser meshes
so that the whole default suite stays fast. ``coarse_case`` returns a validated case,
``write_case`` writes a case (or any nested dict) as a TOML file for the CLI and subprocesses.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from adaptive_wear.case import load_case, with_overrides

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "cases" / "demo.toml"
DEMO_FORCE = ROOT / "cases" / "demo_force.toml"

#: Coarse demo (displacement control): 2 mm meshes (about 830 articular nodes), 50 steps.
COARSE = {
    "geometry.insert.edge_length_mm": 2.0,
    "geometry.femoral.edge_length_mm": 2.0,
    "simulator.steps_per_cycle": 50,
}
#: Coarse demo_force: 1.5 mm meshes (about 1.5k articular nodes), 50 steps.
COARSE_FORCE = {
    "geometry.insert.edge_length_mm": 1.5,
    "geometry.femoral.edge_length_mm": 1.5,
    "simulator.steps_per_cycle": 50,
}


def coarse_case(path=DEMO, overrides=None):
    """The case at ``path`` with the coarse settings (and ``overrides``) applied."""
    base = COARSE_FORCE if Path(path).name == DEMO_FORCE.name else COARSE
    return with_overrides(load_case(path), {**base, **(overrides or {})})


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str | Path):
        return json.dumps(str(v))  # a TOML basic string
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} to TOML")


def toml_text(data: dict, prefix: str = "") -> str:
    """TOML text of a nested dict (sub-dicts become tables, ``axes`` an inline table)."""
    lines, tables = [], []
    for k, v in data.items():
        if isinstance(v, dict) and k != "axes":
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = []
    if prefix and (lines or not tables):
        out.append(f"[{prefix}]")
    out += lines
    for k, v in tables:
        out.append(toml_text(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(out) + "\n"


def write_case(path, case_or_dict) -> Path:
    """Write a case (its raw, as-given data) or a nested dict to ``path`` as TOML."""
    data = case_or_dict if isinstance(case_or_dict, dict) else case_or_dict.raw
    p = Path(path)
    p.write_text(toml_text(data), encoding="utf-8")
    return p


def coarse_model(path=DEMO):
    """(CycleModel, Foundation) of :func:`coarse_case` at ``path``: its geometry built, the
    cycle model and the insert's elastic foundation."""
    from adaptive_wear.cycle import CycleModel
    from adaptive_wear.geometry import build_geometry

    case = coarse_case(path)
    geometry = build_geometry(case)
    model = CycleModel(case, geometry)
    fd = model.foundation(geometry.insert.mesh, geometry.articular_nodes, geometry.thickness_mm)
    return model, fd


#: a two-parameter study of the demo (the sweep tests)
SWEEP_VARY = [
    ("simulator.friction", "uniform(0.02, 0.08)"),
    ("simulator.load_offset_ml_mm", "normal(4.4, 0.8)"),
]


def coarse_demo_file(directory, *, steps: int) -> Path:
    """The demo's case file with 2 mm meshes and ``steps`` steps a cycle, written into
    ``directory`` as coarse.toml (a sweep reads its case from the file)."""
    text = DEMO.read_text()
    for a, b in {
        "edge_length_mm = 1.0": "edge_length_mm = 2.0",
        "steps_per_cycle = 100": f"steps_per_cycle = {steps}",
    }.items():
        assert a in text
        text = text.replace(a, b)
    p = Path(directory) / "coarse.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="session")
def coarse_demo():
    """The coarse demo case (displacement control)."""
    return coarse_case(DEMO)


def foundation_copy(fd, *, positions=None, normals=None, areas=None):
    """A new Foundation with ``fd``'s data (and none of its kept caches or scratch), with
    ``positions`` (n, 3) mm, ``normals`` (n, 3) or ``areas`` (n,) mm^2 replaced if given."""
    from adaptive_wear.foundation import Foundation

    return Foundation(
        positions=fd.positions if positions is None else positions,
        normals=fd.normals if normals is None else normals,
        areas=fd.areas if areas is None else areas,
        thickness=fd.thickness,
        modulus_MPa=fd.modulus,
        law=fd.law,
        field=fd.field,
    )


def jittered_foundation(fd, *, seed: int, normals_first: bool = True):
    """``fd`` (a Foundation) with its nodes jittered like an irregular CAD mesh, node by node.

    Positions move by up to 0.3 of the node spacing (the root of the median node area, mm),
    normals tilt by up to about 5 deg (components +-0.09, renormalised) and areas scale by
    0.5-1.5, so that nothing a kernel does can rely on the parametric grid. Same thickness,
    modulus, law and femoral field. Draws from ``default_rng(seed)``: normals, positions,
    areas (``normals_first``) or positions, normals, areas (the order tests/test_speed.py and
    tests/test_solver_compiled_steps.py were written with; another draw of the coarse
    demo_force insert does not converge at step 24 of the compiled-steps test's 30).
    """
    import numpy as np

    rng = np.random.default_rng(seed)
    spacing = float(np.sqrt(np.median(fd.areas)))
    if not normals_first:
        positions = fd.positions + rng.uniform(-0.3, 0.3, fd.positions.shape) * spacing
    normals = fd.normals + rng.uniform(-0.09, 0.09, fd.normals.shape)
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    if normals_first:
        positions = fd.positions + rng.uniform(-0.3, 0.3, fd.positions.shape) * spacing
    areas = fd.areas * rng.uniform(0.5, 1.5, len(fd.areas))
    return foundation_copy(fd, positions=positions, normals=normals, areas=areas)


def contact_probes(solver, rng, flexion_ml, pushes):
    """Poses that press the femur into ``solver``'s insert, for kernel comparisons.

    For each (flexion deg, ML offset mm) of ``flexion_ml``: the reference path's first
    contact at a random AP offset (``rng.uniform(-1.5, 1.5)`` mm, drawn in order), then
    pushed down by each of ``pushes`` (mm). Yields (rotation, origin, previous pose
    (rotation, origin) a small motion away, the band's NodeSet at margin 1 mm).
    """
    import numpy as np

    from adaptive_wear import contact_kernel
    from adaptive_wear.simulator import pose_transform

    for flex_deg, ml in flexion_ml:
        q = np.array([np.radians(flex_deg), 0.01, 0.03, ml, rng.uniform(-1.5, 1.5), 0.0])
        with contact_kernel.reference_path():
            q = solver._approach(q)
        for push in pushes:
            qq = q.copy()
            qq[5] -= push
            rot, org = pose_transform(qq, solver.origin_T, solver.setup.medial_sign)
            q_prev = qq + np.array([-0.03, 0.001, 0.01, 0.05, 0.3, -0.01])
            prev = pose_transform(q_prev, solver.origin_T, solver.setup.medial_sign)
            nodes = solver.foundation.nodes(contact_kernel.band(solver.foundation, rot, org, 1.0))
            yield rot, org, prev, nodes


def no_other_threads() -> None:
    """Wait up to 10 s for this process to run no thread but the main one, else skip the
    test: a sweep forks its children only then (``sweep._fork``, the first-build child and
    the figure process), and threads that earlier tests left (a Dask cluster's) would make
    such tests order-dependent."""
    import threading
    import time

    others = [t for t in threading.enumerate() if t is not threading.current_thread()]
    if others and all(t.name.startswith("Dask-Offload") for t in others):
        _restart_dask_offload()
    deadline = time.monotonic() + 10.0
    while threading.active_count() > 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    if threading.active_count() > 1:
        names = [t.name for t in threading.enumerate() if t is not threading.current_thread()]
        pytest.skip(f"threads left by earlier tests in this process: {names}")


def _restart_dask_offload() -> None:
    """distributed keeps one module-level executor whose thread, once started by a Dask
    test, lives as long as the process; swap in a fresh one (its thread starts only when
    used: later Dask tests and workers read the module attribute) and end the old one."""
    from concurrent.futures import ThreadPoolExecutor

    import distributed.utils as du

    old = du._offload_executor
    du._offload_executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="Dask-Offload")
    old.shutdown(wait=True)
