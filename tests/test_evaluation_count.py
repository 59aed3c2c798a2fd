"""CycleSolver.evaluations: every contact evaluation, counted alike on the compiled step
loop and on the Python loop (benchmarks read it; counting through an instrumented
``_evaluate`` switches the compiled loop off)."""

from __future__ import annotations

import pytest
from conftest import DEMO, DEMO_FORCE, coarse_case, jittered_foundation

from adaptive_wear.cycle import CycleModel
from adaptive_wear.geometry import build_geometry
from adaptive_wear.simulator import CycleSolver


def _solvers(path, *, jitter: bool):
    case = coarse_case(path, {"simulator.steps_per_cycle": 30})
    g = build_geometry(case)
    model = CycleModel(case, g)
    fd = model.foundation(g.insert.mesh, g.articular_nodes, g.thickness_mm)
    if jitter:  # nodes under the edge walls (the compiled loop's walled branch)
        fd = jittered_foundation(fd, seed=7, normals_first=False)
    return model, lambda: CycleSolver(fd, origin_T=model.origin_T, setup=model.setup)


@pytest.mark.parametrize(
    ("path", "jitter"), [(DEMO, False), (DEMO_FORCE, False), (DEMO_FORCE, True)]
)
def test_the_compiled_loop_counts_the_evaluations_the_python_loop_makes(monkeypatch, path, jitter):
    model, new_solver = _solvers(path, jitter=jitter)
    fast = new_solver()
    assert fast._loop_ready()  # the compiled loop runs
    fast_result = fast.run(model.inputs)

    calls = [0]
    evaluate = CycleSolver._evaluate

    def counted(self, *a, **k):
        calls[0] += 1
        return evaluate(self, *a, **k)

    monkeypatch.setattr(CycleSolver, "_evaluate", counted)
    ref = new_solver()
    assert not ref._loop_ready()  # an instrumented _evaluate: the Python loop
    ref_result = ref.run(model.inputs)
    assert (ref_result.iterations == fast_result.iterations).all()
    # every evaluation is an _evaluate call or a contact start's evaluation
    assert ref.evaluations == calls[0] + ref.contact_start_evaluations
    assert fast.evaluations == ref.evaluations
    assert fast.contact_start_evaluations == ref.contact_start_evaluations
    assert fast.evaluations > 2 * model.inputs.n_steps
    if path == DEMO_FORCE:
        assert fast.contact_start_evaluations > 0
