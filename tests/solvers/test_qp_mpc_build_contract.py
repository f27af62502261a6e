"""The programs ehas.solvers.qp_mpc assembles (sparse and condensed), row by row, against
expectations written here from the module docstring: the first move's rate rows
|u_0 − u_prev| ≤ du_max are unit rows on u_0 with bounds u_prev ± du_max, and without a
previous command (the first step after construction or a reset) exactly those rows are free.
The cases are those the other QP test files left open (docs/testing/mutation.md,
``qp-mpc-build``).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_qp_mpc import OSQP, make

from ehas.solvers.qp_mpc import MPCSettings

X0 = np.array([0.01, 0.0, 0.2, 0.0])
Q0 = [0.0]
DU = 50.0
U_PREV = 123.0
"""A previous command whose rate bounds U_PREV ± DU are not the force limits ±U_MAX."""
U_MAX = 800.0


def _first_move_rate_rows(data, n_u: int) -> np.ndarray:
    """Rows of A equal to the unit row on the first input u_0 with bounds U_PREV ± DU."""
    A = data.A.toarray()
    rows = []
    for i in range(A.shape[0]):
        unit = np.flatnonzero(A[i])
        if (unit.size == 1 and A[i, unit[0]] == 1.0 and np.isclose(data.l[i], U_PREV - DU)
                and np.isclose(data.u[i], U_PREV + DU)):
            rows.append((i, unit[0]))
    return np.array(rows)


@pytest.mark.parametrize("settings", [{}, dict(form="condensed", **OSQP),
                                      dict(form="sparse", max_iter=100_000, **OSQP)],
                         ids=["daqp", "osqp-condensed", "osqp-sparse"])
def test_without_a_previous_command_exactly_the_first_move_rate_rows_are_free(settings):
    m = make(MPCSettings(**settings), u_max=U_MAX, du_max=DU)
    given = m.qp_matrices(X0, Q0, u_prev=[U_PREV])
    rows = _first_move_rate_rows(given, m.nu)
    assert rows.shape[0] == m.nu  # one rate row per input of the first move
    free = m.qp_matrices(X0, Q0)  # after construction: no previous command
    changed = np.flatnonzero((free.l != given.l) | (free.u != given.u))
    np.testing.assert_array_equal(changed, rows[:, 0])
    assert np.all(free.l[changed] == -np.inf) and np.all(free.u[changed] == np.inf)
    np.testing.assert_array_equal(free.q, given.q)


@pytest.mark.parametrize("settings", [{}, dict(form="condensed", **OSQP),
                                      dict(form="sparse", max_iter=100_000, **OSQP)],
                         ids=["daqp", "osqp-condensed", "osqp-sparse"])
def test_first_move_after_construction_is_not_rate_limited_on_every_route(settings):
    x_big = np.array([0.0, 0.05, 0.0, 0.0])
    first = make(MPCSettings(**settings), u_max=U_MAX, du_max=DU).solve(x_big, Q0)
    assert first.status == "solved" and abs(first.u0[0]) > 4 * DU
    held = make(MPCSettings(**settings), u_max=U_MAX, du_max=DU).solve(x_big, Q0,
                                                                       u_prev=[0.0])
    assert abs(held.u0[0]) <= DU + 1e-3  # OSQP meets the bound to its tolerance
