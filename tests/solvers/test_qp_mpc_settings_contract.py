"""Contract of ehas.solvers.qp_mpc's settings classes and solution (target
``qp-mpc-rest-settings``, docs/testing/mutation.md): the weights kept as given (only
symmetrised), the limits whose entries are missing refused by name, and the diagnostics of
an OSQP step taken from the solver's own solution vector, in the layout QPData documents."""

from __future__ import annotations

import re

import numpy as np
import pytest

from ehas.errors import ParameterError
from ehas.solvers.qp_mpc import QPMPC, MPCConstraints, MPCSettings, MPCWeights

# a damped oscillator with two road inputs and an input feedthrough into one soft limit
A2 = np.array([[0.0, 1.0], [-4.0, -0.4]])
B2 = np.array([[0.0], [1.0]])
E2 = np.array([[0.0, 0.0], [1.0, 0.5]])
CZ2, DZU2, DZQ2 = np.eye(2), np.zeros((2, 1)), np.zeros((2, 2))


def _refused(message: str, make_it) -> None:
    with pytest.raises(ParameterError, match="^" + re.escape(message) + "$"):
        make_it()


def test_weights_keep_r_and_q_as_given_when_they_are_symmetric():
    # the symmetrisation ½(M + Mᵀ) of a symmetric matrix is the matrix itself, entry by entry
    w = MPCWeights([[2.0, 0.5], [0.5, 3.0]], [[4.0, 1.0], [1.0, 5.0]])
    np.testing.assert_array_equal(w.Q_z, [[2.0, 0.5], [0.5, 3.0]])
    np.testing.assert_array_equal(w.R, [[4.0, 1.0], [1.0, 5.0]])
    # R within the symmetry tolerance (1e-10 relative) is averaged with its transpose
    r = MPCWeights([[1.0]], [[4.0, 1.0], [1.0 + 2e-12, 5.0]]).R
    assert r[0, 1] == r[1, 0] == pytest.approx(1.0 + 1e-12, rel=0, abs=1e-16)
    assert (r[0, 0], r[1, 1]) == (4.0, 5.0)


def test_limits_with_a_missing_entry_are_refused_by_name():
    # a None among the entries is a limit not given: refused, not passed on as NaN
    _refused("MPCConstraints.u_max: received [1.0, None], allowed finite values > 0",
             lambda: MPCConstraints([1.0, None]))
    _refused("MPCConstraints.u_max: received None, allowed finite values > 0",
             lambda: MPCConstraints(None))
    _refused("MPCConstraints.du_max: received [2.0, None], allowed None or finite > 0",
             lambda: MPCConstraints([1.0, 1.0], [2.0, None]))


def test_osqp_diagnostics_are_the_solvers_own_slacks_in_the_documented_layout():
    # condensed OSQP route: w = [u_0..u_{N-1}, s_0..s_N] (QPData), the slacks s_k a fraction
    # of c_max; the diagnostics report them (clipped at 0), not a re-simulation of the plan
    N, nc = 5, 1
    c_max = 0.5
    cons = MPCConstraints(5.0, None, [[1.0, 0.0]], [[0.2]], [[0.1, -0.3]], [c_max])
    st = MPCSettings(dt=0.05, horizon=N, solver="osqp", form="condensed")
    m = QPMPC(A2, B2, E2, CZ2, DZU2, DZQ2, MPCWeights(np.eye(2), [[0.1]]), cons, st)
    x0, q0 = np.array([0.9, 1.0]), np.array([0.3, -0.2])
    sol = m.solve(x0, q0)
    assert sol.status == "solved" and not sol.used_fallback
    w = np.array(sol._w)  # the solution vector the step hands to its diagnostics
    assert w.shape == (N + (N + 1) * nc,)
    np.testing.assert_array_equal(sol.u_plan, np.clip(w[:N].reshape(N, 1), -5.0, 5.0))
    s = np.maximum(w[N:].reshape(N + 1, nc), 0.0)
    np.testing.assert_array_equal(sol.slack, s * c_max)
    assert sol.slack_max == float(s.max())
    assert sol.slack_max > 0.5  # the step-N limit is broken: the case has a slack to report
    # the violations of the plan's rollout, by hand: c_k = x_k[0] + 0.2 u_k + 0.1 q_1 − 0.3 q_2
    # (no u_N at k = N); they agree with the QP's slacks only to OSQP's tolerance (eps 1e-4
    # on rows of order 1, measured 1.0e-4 in units of c): a re-simulation is not what is
    # reported, and the margin 5e-4 is that tolerance, 5x
    X = sol.x_plan
    u = np.append(sol.u_plan[:, 0], 0.0)
    c = X[:, 0] + 0.2 * u + 0.1 * q0[0] - 0.3 * q0[1]
    v = np.maximum(np.abs(c) - c_max, 0.0)
    gap = np.abs(sol.slack[:, 0] - v).max()
    assert 1e-7 < gap < 5e-4


@pytest.mark.parametrize("bad", ["abc", "3", 1 + 1j, True, [True, 2.0], [[1.0], [1.0, 2.0]]])
def test_limits_that_are_not_real_numbers_are_refused_by_name(bad):
    # a text, a complex number or a truth value is not a force: the typed error names the
    # field (numpy's own ValueError / TypeError, or a silent 3.0 N or 1.0 N, before the fix)
    _refused(f"MPCConstraints.u_max: received {bad}, allowed finite values > 0",
             lambda: MPCConstraints(bad))
    _refused(f"MPCConstraints.du_max: received {bad}, allowed None or finite > 0",
             lambda: MPCConstraints(1.0, bad))
