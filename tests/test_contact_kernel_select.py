"""``contact_kernel._select_fast`` (the per-node pass of an evaluation, vectorised) gives
``_select``'s values in ``_select``'s places, bit for bit.

``_select`` is the scalar pass, one branch per node on its contact, that ``_contact`` runs
(the edge-wall pass and the path with numpy's arctan2 from Python use it, and
tests/test_speed.py compares it, through ``loads``, with the numpy reference path).
``_select_fast`` computes every node's depth, pressure and dp/dd in a loop without
branches, then lists the walled and loaded nodes and copies the loaded nodes' inputs into
the table. Compared here:

- on synthetic Newton states that reach every branch: depths positive, negative, zero,
  NaN and infinite (off the field), nodes under an edge wall in and out of contact, thin
  and thick nodes, under both pressure laws (the log law past its linear continuation at
  0.9 of the thickness too), the band whole and split in blocks that continue the counts;
- through ``loads`` on the demo and on a jittered CAD-like insert, at poses in the dish and
  under the edge walls, under both laws, with and without friction: the evaluation in one
  compiled call (``_select_fast``) equals the separate calls (``_select``) bit for bit.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from conftest import DEMO, coarse_case, contact_probes, jittered_foundation

from adaptive_wear import contact_kernel
from adaptive_wear.cycle import CycleModel
from adaptive_wear.geometry import build_geometry
from adaptive_wear.simulator import CycleSolver

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")

MODULUS_MPA = 463.0


def _state(rng, k):
    """Newton state (6, k), walled flags, positions, normals, areas, thicknesses."""
    newton = rng.normal(size=(6, k))
    depth = rng.uniform(-1.0, 4.0, size=k)
    special = rng.integers(0, 8, size=k)
    depth[special == 0] = 0.0
    depth[special == 1] = np.nan
    depth[special == 2] = np.inf
    depth[special == 3] = -np.inf
    newton[0] = depth
    walled = rng.random(k) < 0.1
    pos = rng.normal(scale=20.0, size=(k, 3))
    nrm = rng.normal(size=(k, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    area = rng.uniform(0.1, 1.0, size=k)
    thick = rng.uniform(1.0, 8.0, size=k)
    return newton, walled, pos, nrm, area, thick


def _scalar(newton, walled_n, pos, nrm, area, thick, log_law):
    k = pos.shape[0]
    out = [np.full(k, 7.0), np.full(k, 7.0), np.full(k, 7.0), np.full(k, -5, np.int64)]
    table = np.full(contact_kernel._table_size(k), 3.0)
    nw, nc = contact_kernel._select(
        newton, walled_n, pos, nrm, area, thick, MODULUS_MPA, log_law,
        contact_kernel._NO_INDEX, contact_kernel._NO_DEPTH, contact_kernel._NO_NORMAL,
        *out, table,
    )  # fmt: skip
    return out, table, nw, nc


def _fast(newton, walled_n, pos, nrm, area, thick, log_law, block):
    k = pos.shape[0]
    depth, pressure, dp, walled = (np.full(k, 7.0), np.full(k, 7.0), np.full(k, 7.0),
                                   np.full(k, -5, np.int64))  # fmt: skip
    table = np.full(contact_kernel._table_size(k), 3.0)
    nw = nc = 0
    for b0 in range(0, k, block):
        b1 = min(k, b0 + block)
        flag, idx = np.empty(b1 - b0, np.uint8), np.empty(b1 - b0, np.int64)
        nw, nc = contact_kernel._select_fast(
            np.ascontiguousarray(newton[:, b0:b1]), walled_n[b0:b1], b0, pos[b0:b1],
            nrm[b0:b1], area[b0:b1], thick[b0:b1], MODULUS_MPA, log_law, depth[b0:b1],
            pressure[b0:b1], dp[b0:b1], walled, nw, nc, flag, idx, table,
        )  # fmt: skip
    return [depth, pressure, dp, walled], table, nw, nc


@pytest.mark.parametrize("log_law", [False, True], ids=["linear", "log"])
@pytest.mark.parametrize("k", [1, 5, 64, 300])
def test_fast_equals_scalar_on_every_branch(log_law, k):
    rng = np.random.default_rng(k + 100 * log_law)
    args = _state(rng, k)
    ref, ref_table, nw, nc = _scalar(*args, log_law)
    for block in (k, 7, 64):
        got, table, gw, gc = _fast(*args, log_law, block)
        assert (gw, gc) == (nw, nc)
        for a, b in zip(ref[:3], got[:3], strict=True):
            assert np.array_equal(a, b)
        assert np.array_equal(ref[3][:nw], got[3][:nw])
        used = contact_kernel.CHUNK + contact_kernel._table_size(nc) - contact_kernel.CHUNK
        # the inputs of the nc loaded nodes: full chunks and the first nc % 64 columns of the last
        cn = contact_kernel.CHUNK_NODES
        cols = np.zeros(used, bool)
        for c in range(nc):
            o = contact_kernel.CHUNK + (c // cn) * contact_kernel.CHUNK_IN + c % cn
            cols[o + cn * np.arange(contact_kernel.CHUNK_IN_ROWS)] = True
        assert np.array_equal(ref_table[:used][cols], table[:used][cols])
    if k >= 64:  # every branch reached
        depth = args[0][0]
        d_ok = np.isfinite(depth) & (depth > 0)
        assert args[1].any() and (~np.isfinite(depth)).any() and (depth == 0).any()
        assert 0 < nc < d_ok.sum()  # walled nodes in contact left out
        if log_law:
            assert (depth[d_ok] > 0.9 * args[5][d_ok]).any()  # the linear continuation


@pytest.fixture(scope="module")
def solvers():
    case = coarse_case(DEMO)
    geometry = build_geometry(case)
    model = CycleModel(case, geometry)
    fd = model.foundation(geometry.insert.mesh, geometry.articular_nodes, geometry.thickness_mm)
    moved = jittered_foundation(fd, seed=23)
    out = []
    for f in (fd, moved):
        for law in ("linear", "log"):
            g = copy.copy(f)
            g.law = law
            for attr in ("_kernel_work", "_kernel_work_room"):
                if hasattr(g, attr):
                    delattr(g, attr)
            out.append(CycleSolver(g, origin_T=model.origin_T, setup=model.setup))
    return out


_IDS = ["demo-linear", "demo-log", "jittered-linear", "jittered-log"]


@pytest.mark.parametrize("which", range(4), ids=_IDS)
def test_loads_one_call_equals_separate_calls(solvers, which, monkeypatch):
    solver = solvers[which]
    rng = np.random.default_rng(31)
    flexion_ml = ((5.0, 0.3), (30.0, 7.5), (55.0, -8.0))
    loaded = 0
    for rot, org, prev, nodes in contact_probes(solver, rng, flexion_ml, (0.3, 1.5)):
        for mu in (0.0, 0.04):
            args = (solver.foundation, rot, org, nodes, prev, mu, 1e-3)
            one = [a.copy() for a in contact_kernel.loads(*args)]
            with monkeypatch.context() as mp:
                mp.setattr(contact_kernel, "USE_NUMPY_LOOP", False)
                sep = contact_kernel.loads(*args)
            for a, b in zip(one, sep, strict=True):
                assert np.array_equal(a, b)
            loaded += int((one[0] > 0).sum())
    assert loaded > 0
