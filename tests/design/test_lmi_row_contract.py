"""The LMI margin's check row (ehas.design.lyapunov.robust_lmi_check), word for word.

The row is a pure function of a :class:`RobustMargin`; the margins themselves are pinned
against analytic families in test_check_anchors.py.  Here the margin is given, and the
row's name, verdict at the limit, figure, limit text and detail are typed out by hand.
"""

from __future__ import annotations

from ehas.design.lyapunov import RobustMargin, robust_lmi_check


def _margin(scale: float, method: str) -> RobustMargin:
    return RobustMargin(scale=scale, feasible_at_one=scale >= 1.0, s_max=3.0, tol=0.02,
                        P=None, n_solves=7, method=method)


def test_common_margin_row_word_for_word_and_passing_at_the_limit():
    row = robust_lmi_check(_margin(1.25, "common"), required=1.25)
    assert row.name == "lmi.robust_margin"
    assert row.passed is True  # exactly at the required scale: >=
    assert isinstance(row.figure, float) and row.figure == 1.25
    assert row.limit == ">= 1.25"
    assert row.detail == ("common quadratic Lyapunov function up to s = 1.25 (bisection "
                          "over [0, 3], resolution 0.02, 7 LMI solves); s = 1 is the "
                          "design box")


def test_parameter_dependent_margin_row_and_its_own_name():
    row = robust_lmi_check(_margin(0.5, "parameter-dependent"), name="lmi.other")
    assert (row.name, row.passed, row.figure, row.limit) == ("lmi.other", False, 0.5, ">= 1")
    assert row.detail == ("parameter-dependent Lyapunov function up to s = 0.5 (bisection "
                          "over [0, 3], resolution 0.02, 7 LMI solves); s = 1 is the "
                          "design box")
