"""The Block contract and its composition, against hand-composed expectations."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ehas.errors import CodegenError, ParameterError
from ehas.solvers.block import (
    CasadiBlock,
    PythonBlock,
    Signal,
    connect,
    feedback,
    fixed_input,
    series,
    static_block,
)

DT = 1e-2


def _linear(name: str, a, b, c, d, u: Signal, y: Signal) -> CasadiBlock:
    """x+ = A x + B u, y = C x + D u as a CasADi block."""
    a, b, c, d = (np.atleast_2d(np.asarray(m, float)) for m in (a, b, c, d))
    x = ca.SX.sym("x", a.shape[0])
    uu = ca.SX.sym(u.name, u.size)
    fun = ca.Function(name, [x, uu], [ca.mtimes(ca.DM(a), x) + ca.mtimes(ca.DM(b), uu),
                                      ca.mtimes(ca.DM(c), x) + ca.mtimes(ca.DM(d), uu)])
    return CasadiBlock(fun, [u], [y], DT, name=name)


def _random_system(rng, n, m, p):
    return (0.5 * rng.standard_normal((n, n)), rng.standard_normal((n, m)),
            rng.standard_normal((p, n)), rng.standard_normal((p, m)))


def test_series_of_two_linear_blocks_is_the_product_system():
    rng = np.random.default_rng(1)
    a1, b1, c1, d1 = _random_system(rng, 3, 2, 2)
    a2, b2, c2, d2 = _random_system(rng, 2, 2, 1)
    first = _linear("first", a1, b1, c1, d1, Signal("u", 2, "N"), Signal("v", 2, "m"))
    second = _linear("second", a2, b2, c2, d2, Signal("v", 2, "m"), Signal("y", 1, "m/s"))
    chain = series(first, second)
    assert chain.input_names == ("u",) and chain.output_names == ("y",)
    assert chain.n_states == 5 and chain.exportable and chain.sample_time == DT
    # the product system, composed by hand
    a = np.block([[a1, np.zeros((3, 2))], [b2 @ c1, a2]])
    b = np.vstack([b1, b2 @ d1])
    c = np.hstack([d2 @ c1, c2])
    d = d2 @ d1
    x = rng.standard_normal(5)
    for _ in range(20):
        u = rng.standard_normal(2)
        x_next, y = chain.step(x, u)
        # tolerance: a handful of roundings of O(1) products
        np.testing.assert_allclose(y, c @ x + d @ u, rtol=0, atol=1e-12)
        np.testing.assert_allclose(x_next, a @ x + b @ u, rtol=0, atol=1e-12)
        x = x_next
    # and its Jacobians are exactly the product matrices
    f = chain.step_function()
    xs, us = ca.SX.sym("x", 5), ca.SX.sym("u", 2)
    xn, yy = f(xs, us)
    jac = ca.Function("j", [xs, us], [ca.jacobian(xn, xs), ca.jacobian(xn, us),
                                      ca.jacobian(yy, xs), ca.jacobian(yy, us)])
    for got, want in zip(jac(np.zeros(5), np.zeros(2)), (a, b, c, d), strict=True):
        np.testing.assert_allclose(np.array(got), want, rtol=0, atol=1e-14)


def test_feedback_of_an_integrator_is_the_analytic_closed_loop():
    k, r, x0 = 3.0, 0.7, -0.4
    integrator = _linear("integrator", [[1.0]], [[DT]], [[1.0]], [[0.0]],
                         Signal("u", 1, "m/s"), Signal("y", 1, "m"))
    gain = static_block("gain", [Signal("y", 1, "m")], [Signal("rate", 1, "m/s")],
                        lambda y: k * y)
    loop = feedback(integrator, gain)
    assert loop.input_names == ("reference",) and loop.output_names == ("y",)
    x = np.array([x0])
    ys = []
    for _ in range(50):
        x, y = loop.step(x, np.array([r]))
        ys.append(float(y[0]))
    n = np.arange(50)
    # x_{n+1} = (1 - k dt) x_n + dt r, output y_n = x_n
    expected = r / k + (x0 - r / k) * (1.0 - k * DT) ** n
    np.testing.assert_allclose(ys, expected, rtol=0, atol=1e-13)
    # the closed-loop pole is 1 - k dt
    f = loop.step_function()
    xs = ca.SX.sym("x", 1)
    pole = float(ca.Function("p", [xs], [ca.jacobian(f(xs, 0)[0], xs)])(0.0))
    assert pole == pytest.approx(1.0 - k * DT, abs=1e-15)


def test_unity_positive_feedback_and_an_algebraic_loop():
    integrator = _linear("integrator", [[1.0]], [[DT]], [[1.0]], [[0.0]],
                         Signal("u", 1, "-"), Signal("y", 1, "-"))
    loop = feedback(integrator, sign=+1.0)
    x_next, y = loop.step(np.array([2.0]), np.array([1.0]))
    assert float(x_next[0]) == pytest.approx(2.0 + DT * (1.0 + 2.0), abs=1e-15)
    assert float(y[0]) == 2.0
    direct = _linear("direct", [[1.0]], [[DT]], [[1.0]], [[1.0]],
                     Signal("u", 1, "-"), Signal("y", 1, "-"))
    with pytest.raises(ParameterError, match="algebraic loop"):
        feedback(direct)


def test_connect_wires_by_name_and_names_an_unmatched_signal():
    law = static_block("law", [Signal("body_state", 2, "m"), Signal("road", 1, "m")],
                       [Signal("force", 1, "N")], lambda xb, q: 10.0 * (xb[0] - q))
    select = static_block("select", [Signal("plant_state", 3, "m")],
                          [Signal("body_state", 2, "m")], lambda x: x[:2])
    loop = static_block("loop", [Signal("force", 1, "N"), Signal("plant_state", 3, "m")],
                        [Signal("command", 1, "A")], lambda f, x: f - x[2])
    cascade = connect([select, law, loop], inputs=["plant_state", "road"],
                      outputs=["command"], name="cascade")
    assert cascade.input_names == ("plant_state", "road")
    (_, cmd) = cascade.step(np.zeros(0), np.array([0.3, 0.0, 2.0]), np.array([0.1]))
    assert float(cmd[0]) == pytest.approx(10.0 * (0.3 - 0.1) - 2.0, abs=1e-14)
    with pytest.raises(ParameterError, match="input 'road' of block 'law' is not fed"):
        connect([select, law, loop], inputs=["plant_state"], outputs=["command"])
    with pytest.raises(ParameterError, match="'nonsense' is no block's output"):
        connect([select, law, loop], inputs=["plant_state", "road"], outputs=["nonsense"])
    wrong = static_block("law", [Signal("body_state", 3, "m"), Signal("road", 1, "m")],
                         [Signal("force", 1, "N")], lambda xb, q: xb[0])
    with pytest.raises(ParameterError, match="size 2, input 'body_state' needs 3"):
        connect([select, wrong, loop], inputs=["plant_state", "road"], outputs=["command"])
    kilo = static_block("loop", [Signal("force", 1, "kN"), Signal("plant_state", 3, "m")],
                        [Signal("command", 1, "A")], lambda f, x: f)
    with pytest.raises(ParameterError, match="units 'N'.*expects 'kN'"):
        connect([select, law, kilo], inputs=["plant_state", "road"], outputs=["command"])


def test_explicit_connections_and_mixed_sample_times():
    a = _linear("a", [[0.5]], [[1.0]], [[1.0]], [[0.0]], Signal("u", 1, "-"),
                Signal("y", 1, "-"))
    b = _linear("b", [[0.25]], [[1.0]], [[2.0]], [[0.0]], Signal("v", 1, "-"),
                Signal("w", 1, "-"))
    both = connect([a, b], [("a.y", "b.v")], inputs=["u"], outputs=["b.w", "a.y"])
    x_next, w, y = both.step(np.array([1.0, 1.0]), np.array([2.0]))
    np.testing.assert_array_equal(x_next, [0.5 + 2.0, 0.25 + 1.0])
    assert (float(w[0]), float(y[0])) == (2.0, 1.0)
    with pytest.raises(ParameterError, match="block 'a' has no output 'nope'"):
        connect([a, b], [("a.nope", "b.v")], inputs=["u"], outputs=["b.w"])
    slow = CasadiBlock(b.step_function(), b.inputs, b.outputs, 2 * DT, name="b")
    with pytest.raises(ParameterError, match="one common sample time"):
        connect([a, slow], [("a.y", "b.v")], inputs=["u"], outputs=["b.w"])


def test_python_blocks_compose_to_the_same_numbers_and_cannot_be_exported():
    a = _linear("a", [[0.9]], [[DT]], [[1.0]], [[0.0]], Signal("u", 1, "-"),
                Signal("y", 1, "-"))
    gain = static_block("g", [Signal("y", 1, "-")], [Signal("z", 1, "-")], lambda y: -4.0 * y)
    calls = []
    py_gain = PythonBlock("g", None, gain.inputs, gain.outputs,
                          step=lambda x, y: (x, -4.0 * np.asarray(y)),
                          reset=lambda: calls.append("reset"))
    cas = series(a, gain)
    mixed = series(a, py_gain)
    assert not mixed.exportable and cas.exportable
    with pytest.raises(CodegenError, match="cannot be exported"):
        mixed.step_function()
    mixed.reset()
    assert calls == ["reset"]
    x_c = x_p = np.array([0.2])
    for u in np.linspace(-1, 1, 7):
        x_c, z_c = cas.step(x_c, np.array([u]))
        x_p, z_p = mixed.step(x_p, np.array([u]))
        np.testing.assert_array_equal(x_c, x_p)
        np.testing.assert_array_equal(z_c, z_p)


def test_fixed_input_feeds_zeros_and_keeps_the_port():
    law = static_block("law", [Signal("plant_state", 2, "m"), Signal("road", 1, "m")],
                       [Signal("command", 1, "N")], lambda x, q: 5.0 * x[0] + 7.0 * q)
    blind = fixed_input(law, "road")
    assert blind.input_names == law.input_names and blind.name == "law"
    x = np.array([0.1, 0.0])
    (_, seeing) = law.step(np.zeros(0), x, np.array([1.0]))
    (_, blinded) = blind.step(np.zeros(0), x, np.array([1.0]))
    assert float(seeing[0]) == pytest.approx(0.5 + 7.0)
    assert float(blinded[0]) == pytest.approx(0.5)
    f = blind.step_function()
    q = ca.SX.sym("q")
    assert not ca.depends_on(f(ca.SX.zeros(0), ca.SX.sym("x", 2), q)[1], q)


def test_signal_and_block_validation():
    with pytest.raises(ParameterError, match="units has 1 entries"):
        Signal("s", 2, "mixed", units=("m",))
    with pytest.raises(ParameterError, match="needs per-element units"):
        Signal("s", 2, "mixed")
    with pytest.raises(ParameterError, match="identifier"):
        Signal("a b", 1, "m")
    xs, us = ca.SX.sym("x", 1), ca.SX.sym("u", 2)
    f = ca.Function("f", [xs, us], [xs, us[0]])
    with pytest.raises(ParameterError, match="declares size 3, the function takes 2"):
        CasadiBlock(f, [Signal("u", 3, "-")], [Signal("y", 1, "-")], DT)
    with pytest.raises(ParameterError, match="needs a sample_time"):
        CasadiBlock(f, [Signal("u", 2, "-")], [Signal("y", 1, "-")], None)
    blk = CasadiBlock(f, [Signal("u", 2, "-")], [Signal("y", 1, "-")], DT, x0=[3.0])
    assert blk.step_function().name_in() == ["x", "u"]
    assert blk.step_function().name_out() == ["x_next", "y"]
    np.testing.assert_array_equal(blk.initial_state(), [3.0])
