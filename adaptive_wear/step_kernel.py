"""The Newton loop of one step in one compiled call (``simulator.CycleSolver.solve_step``).

Each Newton iteration of ``solve_step`` is a direction, one to eight trial evaluations of
the contact and a line search's and trust radius' bookkeeping. In Python each piece was a
compiled call of its own (the pose, the contact evaluation, the applied loads, the merits,
the direction: a numba dispatch costs about 1.2 µs plus 0.5 µs an array argument here) and
a dozen lines of Python around them, about 0.05-0.1 s a 10k-node cycle (docs/speed.md,
issue 15). :func:`_run` runs the same loop in compiled code: the direction and first trial
(``solver_kernel._newton_trial``), every evaluation (``contact_kernel._pose``,
``contact_kernel._evaluate``, ``solver_kernel._finish_applied``), the merits, the line
search's acceptance, the trust radius, the best residual and the patience, and the check
that the femur left its band (``CycleSolver._moved``'s arithmetic).

It returns to Python, with a status, for everything else, and Python resumes it where it
stopped (``phase``), so that the iteration path is that of the Python loop number for
number:

- CONVERGED_CHECK: the merit is below the tolerance on a fresh evaluation (Python runs the
  band's completeness check and returns, or widens the band and resumes at EVAL_CURRENT);
- APPROACH: no node in contact (``CycleSolver._approach``, a new band, EVAL_CURRENT);
- FALLBACK: the compiled solve gave no direction (``CycleSolver._fallback_direction``,
  then TRIAL_FROM with the direction in ``dq``);
- WALLED: an evaluation found nodes under an edge wall (Python runs ``loads``' reference
  root search for them and the applied loads, then resumes at ``ist[I_RESUME]``);
- SHORTEN: the line search shortens its step. Python forms the new step size: its
  ``x ** 2`` is libm's ``pow``, which differs from ``x * x`` in the last bit on about
  0.1 % of values, and a compiled square would change the path (rare: 5 of 306 trials in
  a 10k force-control cycle, none in displacement control);
- REBAND: the femur moved ``REBAND_MARGINS`` margins since the band was chosen (a new
  band, the current evaluation stale, TOP);
- BREAK (a non-finite trial, or the patience used up) and END (the iterations used up):
  ``solve_step``'s lines after its loop.

The state lives in ``ist`` (int64) and ``fst`` (float64) at the offsets below, the current
and the trial evaluation in slot ``ist[I_CUR]`` and ``1 - ist[I_CUR]`` of the (2, ...)
output arrays. The Python loop stays as the reference (``ENABLED`` False, the numpy
reference path, ``solver_kernel.COMPILED_SOLVE`` off); ``tests/test_step_kernel.py``
compares the two bit for bit.
"""

from __future__ import annotations

import math

from adaptive_wear.contact_kernel import _evaluate, _njit, _pose
from adaptive_wear.solver_kernel import (
    SOLVED,
    _any_positive,
    _finish_applied,
    _merits,
    _newton_trial,
    _scaled_max,
    _trial_from,
)
from adaptive_wear.wall_kernel import evaluate as _evaluate_walls

#: False: ``solve_step`` runs its Python loop (comparisons, tests).
ENABLED = True

#: Entry phases of :func:`_run`.
EVAL_CURRENT, AFTER_CURRENT, TOP, TRIAL_FROM, TRIAL, AFTER_TRIAL, ACCEPT = range(7)
#: Statuses :func:`_run` returns (see the module docstring).
CONVERGED_CHECK, APPROACH, FALLBACK, WALLED, SHORTEN, REBAND, BREAK, END = range(8)

#: Offsets into ``ist``: iteration, iterations since the best merit, trial number, current
#: slot, stale (the current evaluation is on a band since replaced), the phase to resume at
#: after WALLED, patience (-1: none), max iterations, walled nodes of the evaluation, the
#: solve's status (FALLBACK), any node in contact in slot 0 / 1, evaluations made.
I_IT, I_SINCE, I_TRIAL, I_CUR, I_STALE, I_RESUME, I_PATIENCE, I_MAX = range(8)
I_NW, I_STATUS, I_POS0, I_POS1, I_EVALS = range(8, 13)
N_INT = 13
#: Offsets into ``fst``: merit (largest scaled residual / load), trust radius, best merit,
#: step size alpha, |res| of the line search's base, max |dq| / limit, the trial's merit and
#: norm, load N, tolerance, the re-band distance mm, the insert's lever mm, TRUST_GROWTH.
F_MERIT, F_RADIUS, F_BEST, F_ALPHA, F_NRES, F_SIZE, F_MTRY, F_NTRY = range(8)
F_LOAD, F_TOL, F_REBAND, F_LEVER, F_GROWTH = range(8, 13)
N_FLOAT = 13


@_njit
def _moved(q, q_c, lever):
    """``CycleSolver._moved(q)``: the same sums in the same order (q_c the band's pose)."""
    dx, dy, dz = q[3] - q_c[3], q[4] - q_c[4], q[5] - q_c[5]
    turn = (abs(q[0] - q_c[0]) + abs(q[1] - q_c[1])) + abs(q[2] - q_c[2])
    return math.sqrt(dx * dx + dy * dy + dz * dz) + lever * turn


@_njit
def _evaluate_into(
    slot, x, ist, origin, medial_sign, rot, org, basis, par, w, ap_force, ie_torque, ag, ak,
    g, k, gen, kc, depth, pressure, dp_dd,
    pos, nrm, area, thick, slip_map, rot0, org0, modulus, log_law, mu, eps,
    flat, wall_cell, grid, nx, nt, lay, atan2_fn, atan2_data,
    pose_T, s0, s1, cell, base, corners, walled_n, ptrs, table, walled, walls, params, fixed,
):  # fmt: skip
    """``CycleSolver._evaluate`` at pose x into slot ``slot``; returns the count of walled
    nodes left to Python (then the applied loads are not added yet: Python finishes the
    evaluation). walls: the walled nodes' root search in the call
    (``wall_kernel.evaluate`` with params, fixed, as ``contact_kernel.loads`` calls it),
    else ``contact_kernel._evaluate``, whose walled nodes all go back to Python."""
    _pose(x, origin, medial_sign, rot, org, basis)
    if walls:
        nw = _evaluate_walls(
            pos, nrm, area, thick, rot, org, slip_map, rot0, True, org0, modulus, log_law,
            mu, eps, flat, wall_cell, grid, nx, nt, lay, atan2_fn, atan2_data,
            pose_T, s0, s1, cell, base, corners, walled_n, ptrs, table,
            depth[slot], pressure[slot], dp_dd[slot], walled, gen[slot], kc[slot], params,
            fixed,
        )  # fmt: skip
    else:
        nw = _evaluate(
            pos, nrm, area, thick, rot, org, slip_map, rot0, True, org0, modulus, log_law,
            mu, eps, flat, wall_cell, grid, nx, nt, lay, atan2_fn, atan2_data,
            pose_T, s0, s1, cell, base, corners, walled_n, ptrs, table,
            depth[slot], pressure[slot], dp_dd[slot], walled, gen[slot], kc[slot],
        )  # fmt: skip
    ist[I_EVALS] += 1
    if nw:
        return nw
    _finish_applied(
        basis, gen[slot], kc[slot], x, par, w, ap_force, ie_torque, ag, ak, g[slot], k[slot]
    )
    return 0


@_njit
def _run(
    phase, ist, fst, q, q_try, dq, q_c, free, limit, scale,
    origin, medial_sign, rot, org, basis, par, w, ap_force, ie_torque, ag, ak,
    g, k, gen, kc, depth, pressure, dp_dd,
    pos, nrm, area, thick, slip_map, rot0, org0, modulus, log_law, mu, eps,
    flat, wall_cell, grid, nx, nt, lay, atan2_fn, atan2_data,
    pose_T, s0, s1, cell, base, corners, walled_n, ptrs, table, walled, walls, params, fixed,
):  # fmt: skip
    """``solve_step``'s loop from ``phase`` until a status for Python (module docstring).

    q (6,) the current pose, q_try (6,) the trial pose, dq (k,) the direction over the
    free coordinates ``free`` (k,) int64, limit (k,) their step limits, scale (k,) the
    residual scale; q_c (6,) the band's pose. g (2, 6), k (2, 6, 6): residual and stiffness
    of the two slots; gen (2, 6), kc (2, 6, 6), depth, pressure, dp_dd (2, n): the contact's
    (``contact_kernel._evaluate``'s outputs) for the n band nodes. The other arguments are
    those of ``contact_kernel._evaluate`` and ``solver_kernel._finish_applied``, and
    walls, params, fixed: :func:`_evaluate_into`'s.
    """
    while True:
        if phase == EVAL_CURRENT or phase == TRIAL:
            if phase == EVAL_CURRENT:
                slot = ist[I_CUR]
                x = q
                after = AFTER_CURRENT
            else:
                slot = 1 - ist[I_CUR]
                x = q_try
                after = AFTER_TRIAL
                if ist[I_TRIAL] > 0:
                    alpha = fst[F_ALPHA]
                    for i in range(6):
                        q_try[i] = q[i]
                    for i in range(len(free)):
                        q_try[free[i]] += alpha * dq[i]
            nw = _evaluate_into(
                slot, x, ist, origin, medial_sign, rot, org, basis, par, w, ap_force,
                ie_torque, ag, ak, g, k, gen, kc, depth, pressure, dp_dd,
                pos, nrm, area, thick, slip_map, rot0, org0, modulus, log_law, mu, eps,
                flat, wall_cell, grid, nx, nt, lay, atan2_fn, atan2_data,
                pose_T, s0, s1, cell, base, corners, walled_n, ptrs, table, walled, walls,
                params, fixed,
            )  # fmt: skip
            if nw:
                ist[I_NW] = nw
                ist[I_RESUME] = after
                return WALLED
            phase = after
        elif phase == AFTER_CURRENT:
            c = ist[I_CUR]
            ist[I_POS0 + c] = 1 if _any_positive(pressure[c]) else 0
            fst[F_MERIT] = _scaled_max(g[c], free, scale) / fst[F_LOAD]
            phase = TOP
        elif phase == TOP:
            if ist[I_IT] + 1 > ist[I_MAX]:
                return END
            ist[I_IT] += 1
            if fst[F_MERIT] < fst[F_TOL]:
                if ist[I_STALE] != 0:
                    ist[I_STALE] = 0
                    phase = EVAL_CURRENT
                    continue
                return CONVERGED_CHECK
            c = ist[I_CUR]
            if ist[I_POS0 + c] == 0:
                return APPROACH
            status, n_res, size = _newton_trial(
                k[c], g[c], q, free, limit, fst[F_RADIUS], scale, dq, q_try
            )
            if status != SOLVED:
                ist[I_STATUS] = status
                return FALLBACK
            fst[F_NRES], fst[F_SIZE], fst[F_ALPHA] = n_res, size, 1.0
            ist[I_TRIAL] = 0
            phase = TRIAL
        elif phase == TRIAL_FROM:
            c = ist[I_CUR]
            _, n_res, size = _trial_from(g[c], q, free, limit, fst[F_RADIUS], scale, dq, q_try)
            fst[F_NRES], fst[F_SIZE], fst[F_ALPHA] = n_res, size, 1.0
            ist[I_TRIAL] = 0
            phase = TRIAL
        elif phase == AFTER_TRIAL:
            t = 1 - ist[I_CUR]
            ist[I_POS0 + t] = 1 if _any_positive(pressure[t]) else 0
            m_try, n_try = _merits(g[t], free, scale)
            m_try /= fst[F_LOAD]
            fst[F_MTRY], fst[F_NTRY] = m_try, n_try
            if not (n_try < fst[F_NRES] or fst[F_ALPHA] < 0.02):
                return SHORTEN
            phase = ACCEPT
        elif phase == ACCEPT:
            m_try = fst[F_MTRY]
            if not math.isfinite(m_try):
                return BREAK
            alpha = fst[F_ALPHA]
            taken = alpha * fst[F_SIZE]
            radius = fst[F_RADIUS]
            if alpha == 1.0:
                # min(1.0, max(radius, growth * taken)) with Python's choice among equals
                grown = fst[F_GROWTH] * taken
                wider = grown if grown > radius else radius
                radius = wider if wider < 1.0 else 1.0
            else:
                radius = taken if fst[F_NTRY] < fst[F_NRES] else 1.0
            fst[F_RADIUS] = radius
            for i in range(6):
                q[i] = q_try[i]
            ist[I_CUR] = 1 - ist[I_CUR]
            fst[F_MERIT] = m_try
            ist[I_STALE] = 0
            if m_try < fst[F_BEST]:
                fst[F_BEST] = m_try
                ist[I_SINCE] = 0
            else:
                ist[I_SINCE] += 1
                if ist[I_PATIENCE] >= 0 and ist[I_SINCE] >= ist[I_PATIENCE]:
                    return BREAK
            if _moved(q, q_c, fst[F_LEVER]) >= fst[F_REBAND]:
                return REBAND
            phase = TOP
        else:
            return -1
