"""ehas.solvers.modes against closed forms typed by hand (the ``modes`` mutation target).

The plants are scalar or second-order CasADi ODEs and the laws one-line CasADi blocks, so
every figure has a closed form: the eigenvalues of a 2×2 matrix, the natural frequency
ω_n = √(k) and damping ratio ζ = c/(2√k) of ẍ + c ẋ + k x = 0, the ZOH of ẋ = a x + b u
(e^{aΔt}, b (e^{aΔt} − 1)/a) and N RK4 substeps of it (R(ah)^N with the RK4 polynomial R).

Tolerances: 1e-12 relative for closed forms evaluated in double precision (an eigenvalue of
a well-conditioned 2×2 matrix, an exp, a log); 1e-9 where CasADi's Jacobian of an RK4 tick is
compared (ten chained substeps, each exact to a few ulps).
"""

from __future__ import annotations

import math
import warnings

import casadi as ca
import numpy as np
import pytest

from ehas.errors import DesignError, ParameterError
from ehas.solvers.block import CasadiBlock, Signal
from ehas.solvers.integrate import SimulationSettings
from ehas.solvers.modes import (
    ModeReport,
    damping,
    linear_loop,
    loop_modes,
    map_to_continuous,
    sampled_loop_matrix,
    zoh_loop_matrix,
)
from ehas.solvers.plant import CasadiPlant

# scalar plant ẋ = a x + b u + e q (+ the nonlinear terms of _plant)
A, B, E = -3.0, 2.0, 0.5
DT = 0.01


def _plant(*, alpha: float = 0.0, beta: float = 0.0, gamma: float = 0.0,
           x_rest: float = 0.0, root: str = "") -> CasadiPlant:
    """ẋ = a x + b u + e q + α x² + β u² + γ x q (+ √x or √u, whose derivative at 0 is
    infinite, when ``root`` is "x" or "u")."""
    x, u, q = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("q")
    f = A * x + B * u + E * q + alpha * x ** 2 + beta * u ** 2 + gamma * x * q
    if root:
        f = f + ca.sqrt({"x": x, "u": u}[root])
    return CasadiPlant("lag", ca.Function("f", [x, u, q], [f]), ("p",), ("m",),
                       x_rest=np.array([x_rest]))


def _oscillator(k: float, c: float) -> CasadiPlant:
    """ẍ = −k x − c ẋ + u (unit mass), x = [position, velocity]."""
    x, u, q = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("q")
    f = ca.vertcat(x[1], -k * x[0] - c * x[1] + u + 0 * q)
    return CasadiPlant("osc", ca.Function("f", [x, u, q], [f]), ("p", "v"), ("m", "m/s"))


def _law(command, next_state=None, *, n_x: int = 1, n_c: int = 0, c0=None,
         sample_time: float | None = None, name: str = "law", n_q: int = 1) -> CasadiBlock:
    """A controller block ``(c, plant_state, road) -> (c_next, command)`` from two
    expressions in (c, x, q)."""
    c, x, q = ca.SX.sym("c", n_c), ca.SX.sym("x", n_x), ca.SX.sym("q", n_q)
    nxt = ca.SX(n_c, 1) if next_state is None else ca.vertcat(next_state(c, x, q))
    fun = ca.Function(name, [c, x, q], [nxt, command(c, x, q)])
    return CasadiBlock(fun, [Signal("plant_state", n_x, "-"), Signal("road", n_q, "m")],
                       [Signal("command", 1, "N")], sample_time, x0=c0, name=name)


def _close(a, b, rel: float = 1e-12) -> None:
    np.testing.assert_allclose(np.asarray(a, dtype=complex), np.asarray(b, dtype=complex),
                               rtol=rel, atol=0)


# ----------------------------------------------------------------------------- damping


def test_damping_of_a_second_order_pair_is_its_closed_form() -> None:
    wn, zeta = 2 * math.pi * 3.0, 0.2
    wd = wn * math.sqrt(1 - zeta ** 2)
    lam = np.array([-zeta * wn + 1j * wd, -zeta * wn - 1j * wd, -5.0, 4.0])
    f, z = damping(lam)
    _close(f, [3.0, 3.0, 5 / (2 * math.pi), 4 / (2 * math.pi)])
    _close(z, [zeta, zeta, 1.0, -1.0])


def test_damping_of_the_origin_and_of_tiny_eigenvalues_is_zero() -> None:
    # |λ| <= 1e-12 · max(max|λ|, 1) counts as the origin (ζ = 0), anything larger keeps
    # ζ = −Re λ/|λ|.
    f, z = damping(np.array([0.0, -5e-13, -1.5e-12]))
    assert list(z) == [0.0, 0.0, 1.0]
    assert list(f) == [0.0, 5e-13 / (2 * math.pi), 1.5e-12 / (2 * math.pi)]
    # the scale is the largest |λ| when above 1: 5e-10 is below 1e-12 · 1e3
    _, z = damping(np.array([-1e3, -5e-10, -2e-9]))
    assert list(z) == [1.0, 0.0, 1.0]
    f, z = damping(np.array([]))
    assert f.shape == (0,) and z.shape == (0,)
    # the boundary itself is the origin: |λ| = 1e-12 · 1 exactly
    assert list(damping(np.array([-1e-12, -0.5]))[1]) == [0.0, 1.0]


def test_damping_of_a_pure_integrator_divides_by_no_zero() -> None:
    # ζ of λ = 0 is set, not computed: no division by |λ| = 0 (no RuntimeWarning)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        f, z = damping(np.array([0.0, 0.0j, -2.0]))
    assert list(z) == [0.0, 0.0, 1.0] and list(f) == [0.0, 0.0, 1 / math.pi]


def test_map_to_continuous_is_log_over_dt_on_every_branch() -> None:
    zs = np.array([0.5, -0.5, 0.9 * np.exp(0.3j), 0.9 * np.exp(-0.3j), 0.0, 1.0])
    lam = map_to_continuous(zs, DT)
    _close(lam[:4], [math.log(0.5) / DT, (math.log(0.5) + 1j * math.pi) / DT,
                     (math.log(0.9) + 0.3j) / DT, (math.log(0.9) - 0.3j) / DT])
    assert lam[4] == pytest.approx(math.log(1e-300) / DT, rel=1e-12)
    assert lam[5] == 0.0
    # a real input (list of floats) is taken as complex
    _close(map_to_continuous([0.25], 0.5), [math.log(0.25) / 0.5])


# ----------------------------------------------------------------------- the report


def test_report_of_hand_typed_matrices() -> None:
    wn, zeta = 20.0, 0.3
    cont = np.array([[0.0, 1.0], [-wn ** 2, -2 * zeta * wn]])
    sampled = np.array([[0.5, 0.0], [0.0, -0.25]])
    rep = ModeReport.from_matrices(sampled, DT, 0.4, cont)
    order = np.argsort(rep.sampled_eigenvalues_z.real)
    _close(rep.sampled_eigenvalues_z[order], [-0.25, 0.5])
    assert rep.sampled_eigenvalues_z.dtype == complex
    _close(rep.sampled_eigenvalues[order],
           [(math.log(0.25) + 1j * math.pi) / DT, math.log(0.5) / DT])
    mag = np.abs(rep.sampled_eigenvalues[order])
    _close(rep.sampled_frequencies_hz[order], mag / (2 * math.pi))
    _close(rep.sampled_damping[order], [-math.log(0.25) / DT / mag[0], 1.0])
    wd = wn * math.sqrt(1 - zeta ** 2)
    _close(np.sort_complex(rep.eigenvalues), [-zeta * wn - 1j * wd, -zeta * wn + 1j * wd])
    _close(rep.frequencies_hz, [wn / (2 * math.pi)] * 2)
    _close(rep.damping, [zeta, zeta])
    assert rep.sample_time == DT and rep.threshold == 0.4
    assert rep.worst_mode == pytest.approx((wn / (2 * math.pi), zeta), rel=1e-12)
    assert rep.worst_damping == pytest.approx(zeta, rel=1e-12)
    assert rep.stable and not rep.all_damped
    [(f_bad, z_bad)] = rep.poorly_damped()
    assert (f_bad, z_bad) == pytest.approx((wn / (2 * math.pi), zeta), rel=1e-12)
    # without the continuous matrix: those fields are None and the sampled ones decide
    alone = ModeReport.from_matrices(sampled, DT, 0.41)
    assert alone.eigenvalues is None and alone.frequencies_hz is None and alone.damping is None
    assert alone.worst_damping == pytest.approx(rep.sampled_damping[order][0], rel=1e-12)
    assert alone.all_damped is False  # the z = −0.25 mode has ζ = 0.4037 < 0.41
    assert alone.stable
    assert not ModeReport.from_matrices(np.array([[1.0]]), DT, 0.1).stable
    assert not ModeReport.from_matrices(sampled, DT, 0.1, np.array([[0.0]])).stable


def _report(cont: list[tuple[float, float]] | None, samp: list[tuple[float, float]],
            threshold: float) -> ModeReport:
    """A report whose (frequency, ζ) are given directly (the eigenvalues are not read)."""
    arr = np.array
    return ModeReport(
        eigenvalues=None if cont is None else arr([0.0] * len(cont)),
        frequencies_hz=None if cont is None else arr([f for f, _ in cont]),
        damping=None if cont is None else arr([z for _, z in cont]),
        sampled_eigenvalues_z=arr([0.5] * len(samp)), sampled_eigenvalues=arr([0.0] * len(samp)),
        sampled_frequencies_hz=arr([f for f, _ in samp]), sampled_damping=arr([z for _, z in samp]),
        sample_time=DT, threshold=threshold)


def test_poorly_damped_merges_pairs_within_its_tolerances_and_sorts_by_zeta() -> None:
    # the continuous modes first, then the sampled; ζ strictly below the threshold; a mode
    # within 1e-6·f + 1e-9 in frequency and 1e-6 in ζ of one found is the same mode
    rep = _report([(10.0, 0.05), (10.0 + 0.9e-5, 0.05 + 0.9e-6), (3.0, 0.2)],
                  [(10.0 + 1.1e-5, 0.05), (3.0, 0.05 + 1.1e-6), (7.0, 0.01), (8.0, 0.1),
                   (0.0, 0.0), (0.5e-9, 0.0), (2.5e-9, 0.0)], 0.1)
    assert rep.poorly_damped() == [(0.0, 0.0), (2.5e-9, 0.0), (7.0, 0.01), (10.0, 0.05),
                                   (10.0 + 1.1e-5, 0.05), (3.0, 0.05 + 1.1e-6)]
    assert all(type(f) is float and type(z) is float for f, z in rep.poorly_damped())
    # the tolerances are inclusive: 1e-6·max(f, 1e-9) + 1e-9 in frequency, 1e-6 in ζ; two
    # ζ 0.05 apart at one frequency are two modes
    t = 1e-6 * 1e-9 + 1e-9
    assert _report(None, [(t, 0.0), (0.0, 0.0)], 0.1).poorly_damped() == [(t, 0.0)]
    assert _report(None, [(5.0, 0.0), (5.0, 1e-6)], 0.1).poorly_damped() == [(5.0, 0.0)]
    assert _report(None, [(6.0, 0.01), (6.0, 0.06)], 0.1).poorly_damped() == [(6.0, 0.01),
                                                                              (6.0, 0.06)]
    # a sampled mode equal to a continuous one is not listed twice
    assert _report([(4.0, 0.02)], [(4.0, 0.02)], 0.1).poorly_damped() == [(4.0, 0.02)]
    assert _report(None, [(4.0, 0.02)], 0.02).poorly_damped() == []
    assert _report(None, [(4.0, 0.02)], 0.02).all_damped


def test_table_lists_distinct_modes_side_by_side() -> None:
    rep = _report([(2.0, 0.5), (2.0, 0.5), (1.0, 0.75)],
                  [(3.0, 0.125), (3.0 + 1e-12, 0.125), (3.0, 0.125 + 1e-12), (5.0, 1.0),
                   (5.0, 0.75)], 0.1)
    head = "  f [Hz]     zeta   (continuous)     f [Hz]     zeta   (sampled)"
    pad = " " * 16
    assert rep.table().split("\n") == [
        head,
        "    1.000    0.750" + pad + "    3.000    0.125",
        "    2.000    0.500" + pad + "    5.000    0.750",
        " " * 18 + pad + "    5.000    1.000"]
    # a sampled mode 1e-8 away in frequency, or 1e-8 in ζ, is a row of its own
    rep = _report(None, [(3.0, 0.125), (3.0 + 1e-8, 0.125), (3.0 + 1e-8, 0.125 + 1e-8)], 0.1)
    assert rep.table().split("\n") == [head] + [" " * 18 + pad + "    3.000    0.125"] * 3
    # more continuous rows than sampled: the right column ends empty
    rep = _report([(1.0, 0.5), (2.0, 0.5)], [(3.0, 0.5)], 0.1)
    assert rep.table().split("\n") == [head, "    1.000    0.500" + pad + "    3.000    0.500",
                                       "    2.000    0.500" + pad]
    # the tolerances, 1e-9 · max(f, 1) in frequency and 1e-9 in ζ, are inclusive: exactly
    # 1e-9 apart is the same row; 1.5e-9 Hz apart at 1 Hz is another (1e-9 · 1 Hz)
    rep = _report(None, [(0.0, 0.5), (1e-9, 0.5), (1.0, 0.0), (1.0, 1e-9), (1.0 + 1.5e-9, 1e-9)],
                  0.1)
    assert rep.table().split("\n") == [head] + [
        " " * 18 + pad + row for row in ("    0.000    0.500", "    1.000    0.000",
                                         "    1.000    0.000")]
    # the frequency tolerance is relative above 1 Hz: 1e-8 apart at 1e3 Hz is one mode
    rep = _report([(1e3, 0.5), (1e3 + 1e-7, 0.5)], [(1e3 + 2e-6, 0.5)], 0.1)
    assert rep.table().split("\n") == [head, " 1000.000    0.500" + pad + " 1000.000    0.500"]


# ------------------------------------------------------------- the linearised loop


def test_linear_loop_of_a_nonlinear_scalar_plant_at_its_operating_point() -> None:
    alpha, beta, gamma = 0.7, 0.3, 1.1
    x0, q0, c0 = 0.4, -0.2, 0.6
    kx, kc, fx, fc, u_bias = -1.5, 0.8, 0.25, 0.5, 0.3
    plant = _plant(alpha=alpha, beta=beta, gamma=gamma)
    law = _law(lambda c, x, q: u_bias + kx * x + kc * c + x * q,
               lambda c, x, q: fx * x + fc * c + c * q, n_c=1, sample_time=DT)
    lin = linear_loop(plant, law, x0=np.array([x0]), q0=np.array([q0]), c0=np.array([c0]))
    u0 = u_bias + kx * x0 + kc * c0 + x0 * q0
    assert lin.u0 == pytest.approx([u0], rel=1e-14)
    assert lin.Kx.shape == (1, 1) and lin.Kx[0, 0] == pytest.approx(kx + q0, rel=1e-14)
    assert lin.Kc.shape == (1, 1) and lin.Kc[0, 0] == pytest.approx(kc, rel=1e-14)
    assert lin.Fx.shape == (1, 1) and lin.Fx[0, 0] == pytest.approx(fx, rel=1e-14)
    assert lin.Fc.shape == (1, 1) and lin.Fc[0, 0] == pytest.approx(fc + q0, rel=1e-14)
    a_lin = A + 2 * alpha * x0 + gamma * q0
    assert lin.A.shape == (1, 1) and lin.A[0, 0] == pytest.approx(a_lin, rel=1e-14)
    assert lin.B.shape == (1, 1) and lin.B[0, 0] == pytest.approx(B + 2 * beta * u0, rel=1e-14)
    for m in (lin.A, lin.B, lin.Kx, lin.Kc, lin.Fx, lin.Fc):
        assert m.shape == (1, 1) and m.dtype == float


def test_operating_point_defaults_are_the_rest_state_a_zero_road_and_the_initial_state(
        ) -> None:
    plant = _plant(alpha=0.7, beta=0.3, gamma=1.1, x_rest=0.4)
    law = _law(lambda c, x, q: 0.3 + x + c + x * q, lambda c, x, q: c * q + c * c,
               n_c=1, c0=np.array([0.6]), sample_time=DT)
    lin = linear_loop(plant, law)
    u0 = 0.3 + 0.4 + 0.6
    assert lin.u0 == pytest.approx([u0], rel=1e-14)
    assert lin.A.shape == (1, 1) and lin.A[0, 0] == pytest.approx(A + 2 * 0.7 * 0.4, rel=1e-14)
    assert lin.B.shape == (1, 1) and lin.B[0, 0] == pytest.approx(B + 2 * 0.3 * u0, rel=1e-14)
    assert lin.Kx.shape == (1, 1) and lin.Kx[0, 0] == pytest.approx(1.0, rel=1e-14)
    assert lin.Fc.shape == (1, 1) and lin.Fc[0, 0] == pytest.approx(2 * 0.6, rel=1e-14)


@pytest.mark.parametrize("what,kwargs,n", [("x0", {"x0": np.zeros(2)}, 1),
                                           ("q0", {"q0": np.zeros(3)}, 1),
                                           ("c0", {"c0": np.zeros(1)}, 2)])
def test_operating_point_of_the_wrong_size_names_the_field(what, kwargs, n) -> None:
    law = _law(lambda c, x, q: x, lambda c, x, q: c, n_c=2, sample_time=DT)
    got = int(next(iter(kwargs.values())).size)
    msg = f"mode analysis: {what} has {got} entries; allowed: {n}"
    with pytest.raises(ParameterError) as err:
        linear_loop(_plant(), law, **kwargs)
    assert str(err.value) == msg
    with pytest.raises(ParameterError) as err:
        sampled_loop_matrix(_plant(), law, **kwargs)
    assert str(err.value) == msg


def _root_case(key: str) -> tuple[CasadiPlant, CasadiBlock]:
    """A loop whose Jacobian ``key`` alone is infinite at the origin (d√s/ds at 0)."""
    plant = _plant(root={"A": "x", "B": "u"}.get(key, ""))
    cmd = {"Kx": lambda c, x, q: ca.sqrt(x), "Kc": lambda c, x, q: ca.sqrt(c)}.get(
        key, lambda c, x, q: x + c)
    nxt = {"Fx": lambda c, x, q: ca.sqrt(x), "Fc": lambda c, x, q: ca.sqrt(c)}.get(
        key, lambda c, x, q: x + c)
    return plant, _law(cmd, nxt, n_c=1, sample_time=DT)


@pytest.mark.parametrize("key,name", [("Kx", "dU/dx"), ("Kc", "dU/dc"), ("Fx", "dc+/dx"),
                                      ("Fc", "dc+/dc"), ("A", "df/dx"), ("B", "df/du")])
def test_a_jacobian_that_is_not_finite_is_a_design_error_naming_it(key, name) -> None:
    plant, law = _root_case(key)
    with pytest.raises(DesignError) as err:
        linear_loop(plant, law)
    assert str(err.value) == (f"mode analysis of 'law' on 'lag': the Jacobian {name} at the "
                              "operating point is not finite; allowed: a loop differentiable "
                              "there")
    others = tuple(k for k in ("Kx", "Kc", "Fx", "Fc", "A", "B") if k != key)
    lin = linear_loop(plant, law, required=others)  # left out: no error, the value kept
    assert not np.isfinite(getattr(lin, key)[0, 0])


# --------------------------------------------------------------- the sampled matrices


def test_zoh_loop_matrix_of_a_scalar_plant_and_a_law_with_state() -> None:
    kx, kc, fx, fc = -1.5, 0.8, 0.25, 0.5
    law = _law(lambda c, x, q: kx * x + kc * c, lambda c, x, q: fx * x + fc * c, n_c=1,
               sample_time=DT)
    big, cont = zoh_loop_matrix(_plant(), law, DT)
    ad, bd = math.exp(A * DT), B * math.expm1(A * DT) / A
    np.testing.assert_allclose(big, [[ad + bd * kx, bd * kc], [fx, fc]], rtol=1e-12, atol=0)
    assert cont is None


def test_zoh_loop_matrix_of_a_static_law_and_its_continuous_loop() -> None:
    kx = -1.5
    big, cont = zoh_loop_matrix(_plant(), _law(lambda c, x, q: kx * x), 0.02)
    ad, bd = math.exp(A * 0.02), B * math.expm1(A * 0.02) / A
    np.testing.assert_allclose(big, [[ad + bd * kx]], rtol=1e-12, atol=0)
    np.testing.assert_allclose(cont, [[A + B * kx]], rtol=1e-14, atol=0)


def _rk4(w: float) -> float:
    return 1 + w + w ** 2 / 2 + w ** 3 / 6 + w ** 4 / 24


def test_sampled_loop_matrix_is_the_jacobian_of_rk4_substeps_in_c_x_order() -> None:
    # N RK4 steps of ẋ = a x + b u with u held: x_N = R^N x + (R^N − 1) b u / a
    kx, kc, fx, fc = -1.5, 0.8, 0.25, 0.5
    law = _law(lambda c, x, q: kx * x + kc * c + 7 * q, lambda c, x, q: fx * x + fc * c,
               n_c=1, sample_time=DT)
    settings = SimulationSettings(plant_dt=DT / 10, control_dt=DT)
    rn = _rk4(A * DT / 10) ** 10
    g = (rn - 1) * B / A
    want = [[fc, fx], [g * kc, rn + g * kx]]
    jac = sampled_loop_matrix(_plant(), law, settings)
    np.testing.assert_allclose(jac, want, rtol=1e-9, atol=0)
    # linear loop: the operating point and the constant road do not change it
    jac = sampled_loop_matrix(_plant(), law, settings, x0=np.array([0.3]), q0=np.array([2.0]),
                              c0=np.array([-1.0]))
    np.testing.assert_allclose(jac, want, rtol=1e-9, atol=0)


def test_sampled_loop_matrix_reads_the_operating_point_and_the_road() -> None:
    # ẋ = a x + b u + γ x q: the road held over the tick enters the Jacobian through γ q
    gamma = 1.1
    law = _law(lambda c, x, q: -1.5 * x + c * c, lambda c, x, q: c * x, n_c=1,
               sample_time=DT)
    settings = SimulationSettings(plant_dt=DT / 10, control_dt=DT)
    q0, x0, c0 = 2.0, 0.3, -1.0
    a_eff = A + gamma * q0
    rn = _rk4(a_eff * DT / 10) ** 10
    g = (rn - 1) * B / a_eff
    jac = sampled_loop_matrix(_plant(gamma=gamma), law, settings, x0=np.array([x0]),
                              q0=np.array([q0]), c0=np.array([c0]))
    np.testing.assert_allclose(jac, [[x0, c0], [g * 2 * c0, rn + g * -1.5]], rtol=1e-9, atol=0)
    # the defaults: rest state, zero road, the block's initial state
    lawd = _law(lambda c, x, q: -1.5 * x + c * c, lambda c, x, q: c * x, n_c=1,
                c0=np.array([c0]), sample_time=DT)
    rn0 = _rk4(A * DT / 10) ** 10
    g0 = (rn0 - 1) * B / A
    jac = sampled_loop_matrix(_plant(gamma=gamma, x_rest=x0), lawd, settings)
    np.testing.assert_allclose(jac, [[x0, c0], [g0 * 2 * c0, rn0 + g0 * -1.5]], rtol=1e-9,
                               atol=0)


def test_sampled_loop_matrix_default_settings_and_bad_plant() -> None:
    # default SimulationSettings: control_dt 1e-3 with plant_dt 1e-4 (10 substeps)
    law = _law(lambda c, x, q: -1.5 * x)
    rn = _rk4(A * 1e-4) ** 10
    want = rn + (rn - 1) * B / A * -1.5
    jac = sampled_loop_matrix(_plant(), law)
    assert jac.shape == (1, 1) and jac[0, 0] == pytest.approx(want, rel=1e-9)
    with pytest.raises(ParameterError, match="^sampled_loop_matrix: plant got str"):
        sampled_loop_matrix("car", law)
    with pytest.raises(ParameterError, match="^linear_loop: plant got str"):
        linear_loop("car", law)


# ------------------------------------------------------------------------ loop_modes


def test_loop_modes_zoh_of_an_oscillator_under_pd_is_its_closed_form() -> None:
    # ẍ + (c + kd) ẋ + (k + kp) x = 0: ω_n = √(k + kp), ζ = (c + kd)/(2 ω_n)
    k, c, kp, kd = 100.0, 2.0, 300.0, 6.0
    law = _law(lambda cc, x, q: -kp * x[0] - kd * x[1], n_x=2, sample_time=1e-3)
    rep = loop_modes(_oscillator(k, c), law, threshold=0.25)
    wn = math.sqrt(k + kp)
    zeta = (c + kd) / (2 * wn)
    _close(rep.frequencies_hz, [wn / (2 * math.pi)] * 2)
    _close(rep.damping, [zeta, zeta])
    assert rep.threshold == 0.25 and rep.sample_time == 1e-3
    # the sampled loop: eigenvalues of Ad + Bd K by scipy's expm (a second route)
    import scipy.linalg as sla
    f = np.zeros((3, 3))
    f[:2, :2] = [[0.0, 1.0], [-k, -c]]
    f[:2, 2] = [0.0, 1.0]
    e = sla.expm(f * 1e-3)
    zs = np.linalg.eigvals(e[:2, :2] + e[:2, 2:] @ np.array([[-kp, -kd]]))
    _close(np.sort_complex(rep.sampled_eigenvalues_z), np.sort_complex(zs), rel=1e-11)
    # the sampled pair (ζ 0.1965, a little below the continuous 0.2) first, by ζ
    lam = np.log(zs[0]) / 1e-3
    sampled_pair = (abs(lam) / (2 * math.pi), -lam.real / abs(lam))
    first, second = rep.poorly_damped()
    assert first == pytest.approx(sampled_pair, rel=1e-9)
    assert second == pytest.approx((wn / (2 * math.pi), zeta), rel=1e-12)
    # the tick route without a sample time: the block has none, so 1e-3 s
    tick = loop_modes(_oscillator(k, c), _law(lambda cc, x, q: -kp * x[0] - kd * x[1], n_x=2),
                      method="tick")
    assert tick.sample_time == 1e-3 and tick.eigenvalues is None
    _close(np.sort_complex(tick.sampled_eigenvalues_z), np.sort_complex(zs), rel=1e-6)


def test_loop_modes_sample_time_and_settings_of_each_method() -> None:
    law = _law(lambda c, x, q: -1.5 * x + c, lambda c, x, q: 0.5 * c, n_c=1, sample_time=DT)
    # zoh: the block's sample time unless one is given
    ad, bd = math.exp(A * DT), B * math.expm1(A * DT) / A
    rep = loop_modes(_plant(), law)
    assert rep.sample_time == DT and rep.threshold == 0.1 and rep.eigenvalues is None
    _close(np.sort(rep.sampled_eigenvalues_z.real), sorted([ad - 1.5 * bd, 0.5]))
    rep = loop_modes(_plant(), law, sample_time=0.02, x0=np.array([0.0]), q0=np.array([0.0]))
    ad2, bd2 = math.exp(A * 0.02), B * math.expm1(A * 0.02) / A
    assert rep.sample_time == 0.02
    _close(np.sort(rep.sampled_eigenvalues_z.real), sorted([ad2 - 1.5 * bd2, 0.5]))
    # tick: the block's sample time becomes control_dt (plant_dt 1e-4: 100 substeps)
    rep = loop_modes(_plant(), law, method="tick", threshold=1)
    rn = _rk4(A * 1e-4) ** 100
    assert rep.sample_time == DT and rep.threshold == 1.0
    _close(np.sort(rep.sampled_eigenvalues_z.real),
           sorted([rn + (rn - 1) * B / A * -1.5, 0.5]), rel=1e-9)
    # tick with settings given: they decide (and the operating point is passed on)
    st = SimulationSettings(plant_dt=DT / 5, control_dt=DT)
    rep = loop_modes(_plant(gamma=1.0), law, method="tick", settings=st, q0=np.array([1.0]),
                     x0=np.array([0.0]))
    rn = _rk4((A + 1.0) * DT / 5) ** 5
    _close(np.sort(rep.sampled_eigenvalues_z.real),
           sorted([rn + (rn - 1) * B / (A + 1.0) * -1.5, 0.5]), rel=1e-9)
    # the zoh route reads the operating point too
    rep = loop_modes(_plant(gamma=1.0), law, q0=np.array([1.0]))
    ad3, bd3 = math.exp((A + 1) * DT), B * math.expm1((A + 1) * DT) / (A + 1)
    _close(np.sort(rep.sampled_eigenvalues_z.real), sorted([ad3 - 1.5 * bd3, 0.5]))


@pytest.mark.parametrize("kwargs,msg", [
    ({"threshold": -0.1}, "threshold: got -0.1; allowed: a number in [0, 1]"),
    ({"threshold": 1.5}, "threshold: got 1.5; allowed: a number in [0, 1]"),
    ({"threshold": "0.1"}, "threshold: got '0.1'; allowed: a number in [0, 1]"),
    ({"method": "euler"}, "method: got 'euler'; allowed: 'zoh', 'tick'"),
    ({"sample_time": 0.0}, "sample_time: got 0.0; allowed: a number > 0 s"),
    ({"sample_time": -1e-3}, "sample_time: got -0.001; allowed: a number > 0 s"),
    ({"sample_time": math.inf}, "sample_time: got inf; allowed: a number > 0 s"),
])
def test_loop_modes_refuses_bad_arguments_word_for_word(kwargs, msg) -> None:
    law = _law(lambda c, x, q: -x, sample_time=DT)
    with pytest.raises(ParameterError) as err:
        loop_modes(_plant(), law, **kwargs)
    assert str(err.value) == msg


def test_loop_modes_zoh_without_any_sample_time_is_refused() -> None:
    with pytest.raises(ParameterError) as err:
        loop_modes(_plant(), _law(lambda c, x, q: -x))
    assert str(err.value) == "sample_time: got None; allowed: a number > 0 s"
    # the threshold's ends are allowed
    law = _law(lambda c, x, q: -x, sample_time=DT)
    assert loop_modes(_plant(), law, threshold=0).threshold == 0.0
    assert loop_modes(_plant(), law, threshold=1.0).threshold == 1.0


def test_an_operating_point_given_as_columns_is_the_same_point() -> None:
    alpha, beta, gamma = 0.7, 0.3, 1.1
    plant = _plant(alpha=alpha, beta=beta, gamma=gamma)
    law = _law(lambda c, x, q: 0.3 + x + c[0] * c[1] + x * q,
               lambda c, x, q: ca.vertcat(c[0] * q, c[1] * x), n_c=2, sample_time=DT)
    flat = {"x0": np.array([0.4]), "q0": np.array([-0.2]), "c0": np.array([0.6, 0.1])}
    cols = {k: v.reshape(-1, 1) for k, v in flat.items()}
    lin, lin_cols = linear_loop(plant, law, **flat), linear_loop(plant, law, **cols)
    for key in ("A", "B", "Kx", "Kc", "Fx", "Fc", "u0"):
        assert np.array_equal(getattr(lin, key), getattr(lin_cols, key))
    u0 = 0.3 + 0.4 + 0.6 * 0.1 + 0.4 * -0.2
    assert lin.u0.shape == (1,) and lin.u0[0] == pytest.approx(u0, rel=1e-14)
    np.testing.assert_allclose(lin.Kc, [[0.1, 0.6]], rtol=1e-14, atol=0)
    np.testing.assert_allclose(lin.Fx, [[0.0], [0.1]], rtol=1e-14, atol=0)
    np.testing.assert_allclose(lin.Fc, [[-0.2, 0.0], [0.0, 0.4]], rtol=1e-14, atol=0)
    assert np.array_equal(sampled_loop_matrix(plant, law, **flat),
                          sampled_loop_matrix(plant, law, **cols))
    # the ZOH loop at that point, by hand: [x; c] order
    a_lin = A + 2 * alpha * 0.4 + gamma * -0.2
    b_lin = B + 2 * beta * u0
    ad, bd = math.exp(a_lin * DT), b_lin * math.expm1(a_lin * DT) / a_lin
    kx = 1.0 - 0.2
    big, cont = zoh_loop_matrix(plant, law, DT, **flat)
    np.testing.assert_allclose(big, [[ad + bd * kx, bd * 0.1, bd * 0.6], [0.0, -0.2, 0.0],
                                     [0.1, 0.0, 0.4]], rtol=1e-12, atol=1e-15)
    assert cont is None


def test_loop_modes_linearise_at_the_given_plant_state() -> None:
    alpha, x0 = 0.7, np.array([0.4])
    plant = _plant(alpha=alpha)
    law = _law(lambda c, x, q: -1.5 * x, sample_time=DT)
    a_lin = A + 2 * alpha * 0.4
    z = math.exp(a_lin * DT) + B * math.expm1(a_lin * DT) / a_lin * -1.5
    rep = loop_modes(plant, law, x0=x0)
    _close(rep.sampled_eigenvalues_z, [z])
    _close(rep.eigenvalues, [a_lin + B * -1.5], rel=1e-14)
    # tick: the eigenvalue of the simulator's Jacobian at x0 (not at rest)
    tick = loop_modes(plant, law, method="tick", x0=x0)
    settings = SimulationSettings(control_dt=DT)
    _close(tick.sampled_eigenvalues_z, np.linalg.eigvals(
        sampled_loop_matrix(plant, law, settings, x0=x0)), rel=1e-14)
    rest = np.linalg.eigvals(sampled_loop_matrix(plant, law, settings))
    assert abs(tick.sampled_eigenvalues_z[0] - rest[0]) > 1e-4


def test_sampled_loop_matrix_holds_each_road_input_over_the_tick() -> None:
    # two road inputs: ẋ = a x + b u + (γ1 q1 + γ2 q2) x
    x, u, q = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("q", 2)
    f = A * x + B * u + (0.5 * q[0] - 0.25 * q[1]) * x
    plant = CasadiPlant("two_roads", ca.Function("f", [x, u, q], [f]), ("p",), ("m",))
    law = _law(lambda c, x, q: -1.5 * x, n_q=2)
    settings = SimulationSettings(plant_dt=DT / 10, control_dt=DT)
    a_eff = A + 0.5 * 2.0 - 0.25 * -4.0
    rn = _rk4(a_eff * DT / 10) ** 10
    jac = sampled_loop_matrix(plant, law, settings, q0=np.array([2.0, -4.0]))
    assert jac.shape == (1, 1)
    assert jac[0, 0] == pytest.approx(rn + (rn - 1) * B / a_eff * -1.5, rel=1e-9)


def test_a_controller_sized_for_another_plant_is_refused_word_for_word() -> None:
    law = _law(lambda c, x, q: -x[0], n_x=2)
    msg = "controller 'law': input 'plant_state' has size 2, plant 'lag' needs 1"
    for call in (lambda: sampled_loop_matrix(_plant(), law), lambda: linear_loop(_plant(), law)):
        with pytest.raises(ParameterError) as err:
            call()
        assert str(err.value) == msg
