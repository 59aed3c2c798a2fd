"""What the commands import before their first cycle (issue 15: the imports were 2.4-2.9 CPU
s of every run, sweep and corroborate). Each check runs in a fresh interpreter, so that
nobody makes a heavy library an eager import again by accident."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

#: libraries only a path that is not always taken needs: tables read with pandas, figures,
#: VTK meshes, mesh files, remeshing, the tabulated wear law, CAD axis fits, the .pvd's XML
NOT_BEFORE_THE_CYCLE = (
    "pandas",
    "matplotlib",
    "pyvista",
    "vtkmodules",
    "meshio",
    "trimesh",
    "networkx",
    "gpytoolbox",
    "xml.sax.saxutils",
    "urllib.request",
)


def _modules(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", code + "\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    return set(json.loads(out.stdout.splitlines()[-1]))


#: needed by every cycle (the profiles' interpolants: scipy's, not a copy) but not by a
#: module's import
NOT_ON_IMPORT = ("scipy.interpolate", "scipy.optimize")


def test_cli_import_is_light():
    """``import adaptive_wear.cli`` (every command's first step): no numba, no scipy."""
    loaded = _modules("import adaptive_wear.cli")
    heavy = {"numba", "scipy", *NOT_BEFORE_THE_CYCLE}
    assert not heavy & loaded, sorted(heavy & loaded)


@pytest.mark.parametrize(
    "modules",
    [
        "adaptive_wear.commands, adaptive_wear.run, adaptive_wear.cycle",
        "adaptive_wear.commands, adaptive_wear.sweep, adaptive_wear.corroborate",
        "adaptive_wear.geometry, adaptive_wear.stage, adaptive_wear.writers",
    ],
)
def test_command_modules_leave_the_optional_libraries_unimported(modules):
    loaded = _modules(f"import adaptive_wear.cli, {modules}")
    bad = {m for m in (*NOT_BEFORE_THE_CYCLE, *NOT_ON_IMPORT) if m in loaded}
    assert not bad, sorted(bad)


@pytest.mark.slow  # a build, the kernels' load and a cycle in a fresh process: 10-25 s
def test_one_cycle_of_the_demo_leaves_them_unimported(tmp_path):
    """A generated geometry, the model and one cycle (what sweep's first sample and each
    corroborate case do before their outputs) import none of them."""
    code = (
        "from adaptive_wear.case import load_case, with_overrides\n"
        "from adaptive_wear.cycle import CycleModel\n"
        "from adaptive_wear.geometry import build_geometry\n"
        "from adaptive_wear.cli import demo_case_path\n"
        "case = with_overrides(load_case(demo_case_path()), "
        "{'geometry.insert.edge_length_mm': 2.5, 'simulator.steps_per_cycle': 24})\n"
        "g = build_geometry(case)\n"
        "m = CycleModel(case, g)\n"
        "m.run(g.insert.mesh, g.articular_nodes, g.thickness_mm)\n"
    )
    loaded = _modules(code)
    bad = {m for m in NOT_BEFORE_THE_CYCLE if m in loaded}
    assert not bad, sorted(bad)


def test_the_pvd_writer_still_resolves_lazily():
    code = (
        "import sys\n"
        "import adaptive_wear.writers as w\n"
        "assert 'adaptive_wear.writers.pvd' not in sys.modules\n"
        "from adaptive_wear.writers import read_pvd, write_pvd\n"
        "from adaptive_wear.writers import pvd\n"
        "assert write_pvd is pvd.write_pvd and read_pvd is pvd.read_pvd\n"
        "assert w.write_pvd is pvd.write_pvd\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
