"""``contact_kernel._contact`` in three passes (per node, the loaded nodes' terms
vectorised over a chunked table, the sums in node order) equals the same code run as plain
Python, bit for bit.

Python's float arithmetic is IEEE double arithmetic with one rounding per operation (and
``math.sqrt`` correctly rounded), so the interpreted functions (``py_func``) are an
independent check of the compiled ones: that LLVM's vectorised loops (four nodes an
instruction, chunks of CHUNK_NODES with remainders) neither contract a multiply and add
into an FMA nor reorder a sum, and that the table's chunk layout puts every node's terms
where the sums read them. On the demo and on a jittered insert, at poses in the dish and
under the edge walls (the fixed-depth second pass), with and without friction, with more
loaded nodes than one chunk and a partial last chunk.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import DEMO, coarse_model, contact_probes, jittered_foundation

from adaptive_wear import contact_kernel
from adaptive_wear.simulator import CycleSolver

pytestmark = pytest.mark.skipif(not contact_kernel.AVAILABLE, reason="numba not installed")

_PIECES = (
    "_select", "_terms", "_sum_rows", "_sum_rows2", "_sum_products2", "_sums", "_contact",
)  # fmt: skip


@pytest.fixture(scope="module")
def solvers():
    model, fd = coarse_model(DEMO)
    moved = jittered_foundation(fd, seed=17)
    return [CycleSolver(f, origin_T=model.origin_T, setup=model.setup) for f in (fd, moved)]


@pytest.mark.parametrize("which", [0, 1], ids=["demo", "jittered"])
def test_compiled_equals_interpreted(solvers, which, monkeypatch):
    solver = solvers[which]
    rng = np.random.default_rng(8)
    loaded, walled = [], 0
    flexion_ml = ((5.0, 0.3), (30.0, 7.5), (55.0, -8.0), (70.0, 8.5))
    for rot, org, prev, nodes in contact_probes(solver, rng, flexion_ml, (0.2, 1.0)):
        for mu in (0.0, 0.04):
            args = (solver.foundation, rot, org, nodes, prev, mu, 1e-3)
            compiled = [a.copy() for a in contact_kernel.loads(*args)]
            with monkeypatch.context() as mp:
                mp.setattr(contact_kernel, "USE_NUMPY_LOOP", False)
                for name in _PIECES:
                    mp.setattr(contact_kernel, name, getattr(contact_kernel, name).py_func)
                interpreted = contact_kernel.loads(*args)
            for a, b in zip(compiled, interpreted, strict=True):
                assert np.array_equal(a, b)
            loaded.append(int((compiled[0] > 0).sum()))
            work = contact_kernel._work(solver.foundation, len(nodes.positions))
            walled += int(work[6].any())
    n = contact_kernel.CHUNK_NODES
    assert max(loaded) > n and any(c > n and c % n for c in loaded)  # several chunks
    assert walled > 0  # the fixed-depth pass ran
