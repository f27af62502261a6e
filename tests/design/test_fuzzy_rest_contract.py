"""The rest of the fuzzy engine (ehas.design.fuzzy): the settings' and the inputs' checks, the
approximator's set-up, symbolic basis and sample region, the composite law's block and state
split, the Q0 list; added after mutation testing (docs/testing/mutation.md).

Every refusal is checked word for word (the message names the field, the value and what is
allowed); every accepted value on its boundary; the sample region against numpy's generator
and the grid rule of the docstring written out by hand; the block against the law's own step
function; the state split against the layout of the docstring and against the law itself."""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pytest

from ehas.design.fuzzy import (
    FuzzyApproximator,
    FuzzySettings,
    _per_input,
    _q0_list,
    build_robust_law,
)
from ehas.errors import ParameterError
from ehas.solvers.block import Signal

ONE = ((-1.0, 1.0),)


def _refused(match_all: str, **kw) -> None:
    with pytest.raises(ParameterError) as e:
        FuzzySettings(**kw)
    assert str(e.value) == match_all


# --------------------------------------------------------------------------------------------
# FuzzySettings.__post_init__
# --------------------------------------------------------------------------------------------


def test_input_ranges_are_normalised_and_refused_word_for_word() -> None:
    s = FuzzySettings(input_ranges=np.array([[-1, 1], [0, 2]]))
    assert s.input_ranges == ((-1.0, 1.0), (0.0, 2.0))
    assert type(s.input_ranges) is tuple and type(s.input_ranges[1]) is tuple
    assert all(type(v) is float for pair in s.input_ranges for v in pair)
    s = FuzzySettings(input_ranges=[np.array([0, 3])])       # a numpy pair is a pair
    assert s.input_ranges == ((0.0, 3.0),) and s.n_sets == (3,)
    _refused("input_ranges = (): must be a non-empty sequence of (low, high) pairs",
             input_ranges=())
    _refused("input_ranges = 5: must be a non-empty sequence of (low, high) pairs",
             input_ranges=5)
    _refused("input_ranges[1] = 3.0: must be a (low, high) pair",
             input_ranges=((0.0, 1.0), 3.0))
    _refused("input_ranges[0] = (1.0,): must be a (low, high) pair", input_ranges=((1.0,),))
    _refused("input_ranges[0] = (0.0, 1.0, 2.0): must be a (low, high) pair",
             input_ranges=((0.0, 1.0, 2.0),))
    _refused("FuzzySettings.input_ranges[0][0] = 'a' (of type str): allowed a finite number",
             input_ranges=(("a", 1.0),))
    _refused("FuzzySettings.input_ranges[1][1] = inf: allowed a finite number",
             input_ranges=((0.0, 1.0), (0.0, math.inf)))
    _refused("input_ranges[1] = (2.0, 1.0): low must be < high",
             input_ranges=((0.0, 1.0), (2.0, 1.0)))
    _refused("input_ranges[0] = (1.0, 1.0): low must be < high", input_ranges=((1.0, 1.0),))


def test_n_sets_forms_and_refusals() -> None:
    two = ((0.0, 1.0), (0.0, 2.0))
    assert FuzzySettings(input_ranges=two, n_sets=4).n_sets == (4, 4)
    s = FuzzySettings(input_ranges=two, n_sets=np.int64(2))
    assert s.n_sets == (2, 2) and all(type(n) is int for n in s.n_sets)
    s = FuzzySettings(input_ranges=two, n_sets=[np.int32(2), 5])
    assert s.n_sets == (2, 5) and type(s.n_sets) is tuple
    assert all(type(n) is int for n in s.n_sets) and s.n_rules == 10
    assert FuzzySettings(input_ranges=two, n_sets=np.array([3, 2])).n_sets == (3, 2)
    _refused("n_sets = True: must be an int or a tuple of ints", input_ranges=two, n_sets=True)
    _refused("n_sets = 'ab': must be an int or a tuple of ints", input_ranges=two, n_sets="ab")
    _refused("n_sets = 2.0: must be an int or a tuple of ints", input_ranges=two, n_sets=2.0)
    _refused("n_sets = (3,): needs one entry per input (2)", input_ranges=two, n_sets=(3,))
    _refused("n_sets[1] = 1: must be an integer >= 2", input_ranges=two, n_sets=(3, 1))
    _refused("n_sets[0] = 1: must be an integer >= 2", input_ranges=two, n_sets=1)
    _refused("n_sets[1] = True: must be an integer >= 2", input_ranges=two, n_sets=(3, True))
    _refused("n_sets[0] = 2.0: must be an integer >= 2", input_ranges=two, n_sets=(2.0, 3))


def test_max_rules_bound_and_refusals() -> None:
    two = ((0.0, 1.0), (0.0, 2.0))
    assert FuzzySettings(input_ranges=two, n_sets=(3, 4), max_rules=12).n_rules == 12
    assert FuzzySettings(input_ranges=two, n_sets=(3, 4), max_rules=np.int64(12)).n_rules == 12
    # max_rules = 1 is an allowed integer; two inputs of two sets each are 4 rules, too many
    _refused("n_sets = (2, 2): gives 4 rules, more than max_rules = 1; use fewer inputs or "
             "sets, or raise max_rules", input_ranges=two, n_sets=2, max_rules=1)
    _refused("n_sets = (3, 4): gives 12 rules, more than max_rules = 11; use fewer inputs or "
             "sets, or raise max_rules", input_ranges=two, n_sets=(3, 4), max_rules=11)
    for bad in (True, 12.0, 0, -3):
        _refused(f"max_rules = {bad!r}: must be an integer >= 1", input_ranges=two,
                 max_rules=bad)


def test_width_rule_and_crossing_level() -> None:
    assert FuzzySettings(input_ranges=ONE, width_rule="spacing").width_rule == "spacing"
    _refused("width_rule = 'wide': must be 'crossing' or 'spacing'", input_ranges=ONE,
             width_rule="wide")
    # the open interval (0, 1): its ends refused, points just inside accepted
    for c in (1e-9, 0.999):
        assert FuzzySettings(input_ranges=ONE, crossing_level=c).crossing_level == c
    for c in (0.0, 1.0, -0.5, 1.5):
        _refused(f"crossing_level = {c!r}: must be in (0, 1)", input_ranges=ONE,
                 crossing_level=c)
    _refused("FuzzySettings.crossing_level = inf: allowed a finite number", input_ranges=ONE,
             crossing_level=math.inf)


@pytest.mark.parametrize("field", ["weight_gain", "weight_bound", "eta", "alpha_gain",
                                   "alpha_bound"])
def test_positive_fields_name_themselves(field: str) -> None:
    _refused(f"FuzzySettings.{field} = 0.0: allowed a finite number > 0", input_ranges=ONE,
             alpha0=0.0, **{field: 0.0})


def test_weight_mode_sigma_and_the_robust_gain() -> None:
    _refused("weight_mode = 'clip': must be 'projection' or 'sigma'", input_ranges=ONE,
             weight_mode="clip")
    _refused("FuzzySettings.weight_sigma = -1.0: allowed a finite number >= 0",
             input_ranges=ONE, weight_sigma=-1.0)
    _refused("weight_sigma = 0.0: must be > 0 with weight_mode='sigma'", input_ranges=ONE,
             weight_mode="sigma", weight_sigma=0.0)
    s = FuzzySettings(input_ranges=ONE, weight_mode="sigma", weight_sigma=1e-12)
    assert s.weight_sigma == 1e-12
    assert FuzzySettings(input_ranges=ONE, weight_sigma=0.0).weight_mode == "projection"
    # α̂(0) in the closed interval [0, ᾱ]
    assert FuzzySettings(input_ranges=ONE, alpha0=3.0, alpha_bound=3.0).alpha0 == 3.0
    assert FuzzySettings(input_ranges=ONE, alpha0=0.0).alpha0 == 0.0
    _refused("alpha0 = 3.5: must lie in [0, alpha_bound = 3.0]", input_ranges=ONE, alpha0=3.5,
             alpha_bound=3.0)
    _refused("FuzzySettings.alpha0 = -1.0: allowed a finite number >= 0", input_ranges=ONE,
             alpha0=-1.0)
    _refused("FuzzySettings.alpha_sigma = -1.0: allowed a finite number >= 0",
             input_ranges=ONE, alpha_sigma=-1.0)
    assert FuzzySettings(input_ranges=ONE, alpha_sigma=0.0).alpha_sigma == 0.0


# --------------------------------------------------------------------------------------------
# _per_input
# --------------------------------------------------------------------------------------------


def test_per_input_layouts() -> None:
    two_d = _per_input("centres", np.array([[0.0, 1.0], [2.0, 3.0]]), 2)
    assert [r.tolist() for r in two_d] == [[0.0, 1.0], [2.0, 3.0]]
    ints = _per_input("centres", np.array([[0, 1], [2, 3]]), 2)   # integer rows become floats
    assert [r.tolist() for r in ints] == [[0.0, 1.0], [2.0, 3.0]]
    assert all(r.dtype == np.float64 for r in ints)
    # a 1-D array of widths is one width per input; of centres with one input, the row
    w = _per_input("widths", np.array([0.5, 0.25]), 2)
    assert [r.tolist() for r in w] == [[0.5], [0.25]]
    c = _per_input("centres", np.array([0.0, 1.0, 2.0]), 1)
    assert [r.tolist() for r in c] == [[0.0, 1.0, 2.0]]
    seq = _per_input("centres", [(0, 1), 2], 2)                # ragged, scalars promoted
    assert [r.tolist() for r in seq] == [[0.0, 1.0], [2.0]]
    assert all(r.dtype == float and r.ndim == 1 for r in seq)
    with pytest.raises(ParameterError) as e:
        _per_input("centres", 3.0, 1)
    assert str(e.value) == ("centres = 3.0: must be a sequence of 1-D arrays or a 2-D array, "
                            "one row per input")
    with pytest.raises(ParameterError) as e:
        _per_input("centres", np.array([0.0, 1.0]), 2)         # 1-D centres, two inputs
    assert str(e.value).startswith("centres = array([0., 1.]): must be a sequence")
    with pytest.raises(ParameterError) as e:
        _per_input("widths", [[1.0], [1.0], [1.0]], 2)
    assert str(e.value) == "widths: has 3 rows, the FLS has 2 inputs"
    with pytest.raises(ParameterError) as e:
        _per_input("centres", np.ones((1, 2)), 2)
    assert str(e.value) == "centres: has 1 rows, the FLS has 2 inputs"
    for bad, shown in (([[0.0, 1.0], []], "array([], dtype=float64)"),
                       ([[0.0, 1.0], [0.0, math.nan]], "array([ 0., nan])"),
                       ([[0.0, 1.0], [[0.0], [1.0]]], "array([[0.],\n       [1.]])")):
        with pytest.raises(ParameterError) as e:
            _per_input("centres", bad, 2)
        assert str(e.value) == f"centres[1] = {shown}: must be a non-empty finite 1-D array"
    with pytest.raises(ParameterError) as e:
        _per_input("widths", [[math.inf]], 1)
    assert str(e.value) == "widths[0] = array([inf]): must be a non-empty finite 1-D array"


# --------------------------------------------------------------------------------------------
# The approximator: set-up, symbolic basis, samples, sample region
# --------------------------------------------------------------------------------------------


def _textbook(z: np.ndarray, s: FuzzySettings) -> np.ndarray:
    """λ at one point: product of normalised Gaussian memberships, last input fastest."""
    lam = np.ones(1)
    for zj, c, q in zip(z, s.centres(), s.widths(), strict=True):
        a = np.exp(-((zj - c) ** 2) / (2 * q**2))
        lam = np.kron(lam, a / a.sum())
    return lam


def test_approximator_set_up_and_symbolic_basis() -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0), (0.0, 4.0)), n_sets=(2, 3))
    fa = FuzzyApproximator(s)
    assert fa.settings is s and fa.n_inputs == 2 and fa.n_rules == 6
    assert [c.tolist() for c in fa.centres] == [[-1.0, 1.0], [0.0, 2.0, 4.0]]
    np.testing.assert_array_equal(fa.widths[1], np.full(3, 2.0 / (2 * math.sqrt(2 * math.log(2)))))
    assert fa._basis_fn.name() == "fls_basis"
    assert fa._basis_fn.name_in() == ["x"] and fa._basis_fn.name_out() == ["lambda"]
    x = ca.SX.sym("z", 2)
    lam = ca.Function("f", [x], [fa.basis(x)])
    for z in ((0.3, 1.1), (-0.8, 3.9), (1.0, 0.0)):
        np.testing.assert_allclose(np.asarray(lam(z)).ravel(), _textbook(np.array(z), s),
                                   rtol=1e-13)
        np.testing.assert_allclose(fa.basis_values(np.array(z)), [_textbook(np.array(z), s)],
                                   rtol=1e-13)
    for n in (1, 3):
        with pytest.raises(ParameterError) as e:
            fa.basis(ca.SX.sym("x", n))
        assert str(e.value) == f"x_sym: has {n} entries, the FLS has 2 inputs"
    with pytest.raises(ParameterError) as e:
        FuzzyApproximator({"input_ranges": ONE})
    assert str(e.value) == ("settings = {'input_ranges': ((-1.0, 1.0),)}: must be a "
                            "FuzzySettings instance")


def test_samples_shapes_and_refusals() -> None:
    fa = FuzzyApproximator(FuzzySettings(input_ranges=((-1.0, 1.0), (0.0, 4.0))))
    one = fa._samples([0.5, 2])
    assert one.shape == (1, 2) and one.dtype == float and one.tolist() == [[0.5, 2.0]]
    assert fa._samples([1, 2]).dtype == np.float64               # integer samples as floats
    many = fa._samples(np.array([[0.5, 2.0], [0.0, 1.0], [1.0, 4.0]]))
    assert many.shape == (3, 2)
    for bad, shape in ((np.ones(3), "(3,)"), (np.ones((2, 3)), "(2, 3)"),
                       (np.ones((2, 2, 1)), "(2, 2, 1)"), ([[1.0]], "(1, 1)")):
        with pytest.raises(ParameterError) as e:
            fa._samples(bad)
        assert str(e.value) == f"x: shape {shape}, expected (2,) or (N, 2)"
    for bad in ([0.0, math.nan], [[0.0, 1.0], [math.inf, 0.0]], [-math.inf, 0.0]):
        with pytest.raises(ParameterError) as e:
            fa.basis_values(np.array(bad))
        assert str(e.value) == "x: contains a NaN or an infinite value"


def test_sample_region_uniform_and_grid() -> None:
    s = FuzzySettings(input_ranges=((-1.0, 1.0), (0.0, 4.0)))
    fa = FuzzyApproximator(s)
    lo, hi = np.array([-1.0, 0.0]), np.array([1.0, 4.0])
    for seed in (0, 7):
        want = lo + (hi - lo) * np.random.default_rng(seed).random((5, 2))
        np.testing.assert_array_equal(fa.sample_region(5, seed=seed), want)
    np.testing.assert_array_equal(fa.sample_region(np.int64(5)), fa.sample_region(5, seed=0))
    assert fa.sample_region(1).shape == (1, 2)
    # the grid: ceil(N^(1/n)) points per input, at least 2, ends included, last input fastest
    g = fa.sample_region(9, method="grid")                   # 9^(1/2) = 3 exactly: 3 points
    want = [[a, b] for a in (-1.0, 0.0, 1.0) for b in (0.0, 2.0, 4.0)]
    np.testing.assert_array_equal(g, want)
    assert fa.sample_region(10, method="grid").shape == (16, 2)   # ceil(3.16) = 4
    np.testing.assert_array_equal(fa.sample_region(1, method="grid"),
                                  [[-1.0, 0.0], [-1.0, 4.0], [1.0, 0.0], [1.0, 4.0]])
    three = FuzzyApproximator(FuzzySettings(input_ranges=ONE * 3))
    assert three.sample_region(27, method="grid").shape == (27, 3)  # 27^(1/3) = 3 (rounded)
    for bad in (True, 2.0, "3"):
        with pytest.raises(ParameterError) as e:
            fa.sample_region(bad)
        assert str(e.value) == f"n_samples = {bad!r}: must be an integer >= 1"
    for bad in (0, -2):
        with pytest.raises(ParameterError) as e:
            fa.sample_region(bad)
        assert str(e.value) == f"n_samples = {bad!r}: must be an integer >= 1"
    with pytest.raises(ParameterError) as e:
        fa.sample_region(4, method="sobol")
    assert str(e.value) == "method = 'sobol': must be 'uniform' or 'grid'"


# --------------------------------------------------------------------------------------------
# The composite law: block, state split, Q0 list
# --------------------------------------------------------------------------------------------

B = np.array([2.0, 0.5])
K = np.array([4.0, 1.0])


@dataclass(frozen=True, eq=False)
class TwoChannelLaw:
    """The RMPCLaw fields build_robust_law and RobustRMPCLaw.block read, for ẏ_i = b_i u_i
    with a road feedforward: u_i = −(K_i e_i − ẇ_i + p_i)/b_i, e_i = x_i − w_i."""

    law: ca.Function
    law_unsaturated: ca.Function | None
    error_states: ca.Function
    pseudo_inverse: ca.Function
    gains: tuple
    relative_degrees: tuple
    n_outputs: int
    u_limits: tuple | None
    n_x: int = 2
    n_u: int = 2
    n_p: int = 2
    n_w: int = 4


def two_channel_law() -> TwoChannelLaw:
    x, w, p = ca.SX.sym("x", 2), ca.SX.sym("w", 4), ca.SX.sym("p", 2)
    e = ca.vertcat(*[x[i] - w[2 * i] for i in range(2)])
    u = ca.vertcat(*[-(K[i] * e[i] - w[2 * i + 1] + p[i]) / B[i] for i in range(2)])
    return TwoChannelLaw(
        law=ca.Function("law", [x, w, p], [u]), law_unsaturated=None,
        error_states=ca.Function("err", [x, w, p], [e]),
        pseudo_inverse=ca.Function("pinv", [x, p], [ca.DM(np.diag(1.0 / B))]),
        gains=tuple(np.array([k]) for k in K), relative_degrees=(1, 1), n_outputs=2,
        u_limits=None)


def _settings(**kw) -> FuzzySettings:
    base = dict(input_ranges=((-1.0, 1.0), (-1.0, 1.0)), n_sets=2, weight_gain=50.0,
                weight_bound=5.0, eta=0.1, alpha_gain=20.0, alpha_bound=2.0, alpha0=0.25)
    base.update(kw)
    return FuzzySettings(**base)


STATE = np.array([0.1, -0.2, 0.3, 0.05, -0.4, 0.2, 0.6, -0.1, 0.5, 1.25])
"""Adaptive state of the two-channel law: 4 weights of channel 0, 4 of channel 1, α̂_0, α̂_1."""


def test_block_is_the_law_step_with_zero_reference() -> None:
    law = build_robust_law(two_channel_law(), _settings(), dt=0.02)
    blk = law.block()
    assert blk.name == "rmpc" and blk.sample_time == 0.02 and blk.n_states == 10
    assert blk.step_function().name() == "rmpc_step"
    assert [(s.name, s.size, s.unit) for s in blk.inputs] == [("plant_state", 2, "-"),
                                                                ("road", 2, "m")]
    assert [(s.name, s.size, s.unit) for s in blk.outputs] == [("command", 2, "-")]
    np.testing.assert_array_equal(blk.initial_state(), [0.0] * 8 + [0.25, 0.25])
    x, p = np.array([0.3, -0.5]), np.array([0.7, -0.3])
    nxt, u = blk.step(STATE, x, p)
    want_next, want_u = law.step(STATE, x, np.zeros(4), p)
    np.testing.assert_array_equal(nxt, np.asarray(want_next).ravel())
    np.testing.assert_array_equal(u, np.asarray(want_u).ravel())
    # the road enters (the nominal feeds it forward): a block blind to it gives the step at p = 0
    blind = law.block(road_known=False, name="blind")
    assert blind.name == "blind" and blind.step_function().name() == "blind_step"
    nxt_b, u_b = blind.step(STATE, x, p)
    want_next, want_u = law.step(STATE, x, np.zeros(4), np.zeros(2))
    np.testing.assert_array_equal(u_b, np.asarray(want_u).ravel())
    np.testing.assert_array_equal(nxt_b, np.asarray(want_next).ravel())
    assert np.abs(u_b - u).min() > 0.3                       # p_i/b_i = 0.35 and -0.6 apart
    own = law.block(state=Signal("y", 2, "m"), road=Signal("q", 2, "m"),
                    command=Signal("v", 2, "V"))
    assert [s.name for s in own.inputs] == ["y", "q"] and own.outputs[0].unit == "V"
    np.testing.assert_array_equal(own.step(STATE, x, p)[1], u)


def test_split_state_follows_the_layout_and_the_law() -> None:
    law = build_robust_law(two_channel_law(), _settings(), dt=0.02)
    weights, alpha = law.split_state(list(STATE))
    np.testing.assert_array_equal(weights, np.stack([STATE[:4], STATE[4:8]], axis=1))
    np.testing.assert_array_equal(alpha, [0.5, 1.25])
    # the law agrees: channel i's command carries ω̂_iᵀλ / b_i, with λ at the state x
    x, w = np.array([0.3, -0.5]), np.zeros(4)
    lam = np.asarray(law.basis(x, [0.0, 0.0])).ravel()
    _, u_full = law.step(STATE, x, w, [0.0, 0.0])
    no_w = STATE.copy()
    no_w[:8] = 0.0
    _, u_alpha = law.step(no_w, x, w, [0.0, 0.0])
    np.testing.assert_allclose(np.asarray(u_alpha - u_full).ravel(), lam @ weights / B,
                               rtol=1e-12)
    ints = law.split_state([1] * 10)                          # integers come out as floats
    assert ints[0].dtype == np.float64 and ints[1].dtype == np.float64
    with pytest.raises(ParameterError) as e:
        law.split_state(np.zeros(9))
    assert str(e.value) == "state: has 9 entries, expected 10"
    fls_only = build_robust_law(two_channel_law(), _settings(), dt=0.02, use_robust=False)
    w_only, a_only = fls_only.split_state(STATE[:8])
    np.testing.assert_array_equal(w_only, weights)
    assert a_only.shape == (0,)
    rob = build_robust_law(two_channel_law(), _settings(), dt=0.02, use_fls=False)
    w_none, a_rob = rob.split_state(STATE[8:])
    assert w_none.shape == (0, 2) and a_rob.tolist() == [0.5, 1.25]


def test_q0_list_forms_and_refusals() -> None:
    eyes = _q0_list(None, (2, 1))
    assert [q.tolist() for q in eyes] == [[[1.0, 0.0], [0.0, 1.0]], [[1.0]]]
    assert [q.tolist() for q in _q0_list(3, (1, 2))] == [[[3.0]], [[3.0, 0.0], [0.0, 3.0]]]
    assert [q.tolist() for q in _q0_list(0.5, (1,))] == [[[0.5]]]
    m = np.array([[2.0, 1.0], [1.0, 3.0]])
    same = _q0_list(np.array([[2, 1], [1, 3]]), (2, 2))
    assert len(same) == 2 and all(q.dtype == float for q in same)
    np.testing.assert_array_equal(same[0], m)
    np.testing.assert_array_equal(same[1], m)
    each = _q0_list([4, [[1, 0], [0, 2]]], (1, 2))
    assert [q.tolist() for q in each] == [[[4.0]], [[1.0, 0.0], [0.0, 2.0]]]
    assert all(q.dtype == np.float64 and q.ndim == 2 for q in each)
    for bad, msg in ((-1.0, "Q0 = -1.0: allowed a finite number > 0"),
                     (0, "Q0 = 0: allowed a finite number > 0"),
                     (np.ones(2), "Q0: shape (2,), expected a square 2-D array"),
                     ([np.eye(1)], "Q0: has 1 matrices, expected one per output (2)"),
                     (True, "Q0 = True: must be None, a positive number, a matrix or a "
                            "sequence of matrices"),
                     ({"a": 1}, "Q0 = {'a': 1}: must be None, a positive number, a matrix or "
                                "a sequence of matrices")):
        with pytest.raises(ParameterError) as e:
            _q0_list(bad, (1, 1))
        assert str(e.value) == msg
