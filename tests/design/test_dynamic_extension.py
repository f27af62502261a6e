"""dynamic_extension: the extended system's Lie derivatives against a hand derivation.

Quarter car, states [z_s, z_u, ż_s, ż_u], input U (pushes the body up, the wheel down), road q:

    m_s z̈_s = −k (z_s − z_u) − c (ż_s − ż_u) + U
    m_u z̈_u =  k (z_s − z_u) + c (ż_s − ż_u) − U − k_t (z_u − q)

Extended by the held force: x_e = [z_s, z_u, ż_s, ż_u, U], input v = U̇.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ehas.design.lie import (
    ControlAffineSystem,
    dynamic_extension,
    extended_dynamics,
    lie_derivatives,
    relative_degrees,
)
from ehas.design.rmpc import chen_gains, derive_rmpc
from ehas.errors import ParameterError

MS, MU, K, C, KT = 400.0, 45.0, 14000.0, 1600.0, 240000.0


def quarter_car() -> ControlAffineSystem:
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 1)
    q = ca.SX.sym("q", 1)
    zs, zu, vs, vu = x[0], x[1], x[2], x[3]
    fs = -K * (zs - zu) - C * (vs - vu) + u
    fu = K * (zs - zu) + C * (vs - vu) - u - KT * (zu - q)
    rhs = ca.vertcat(vs, vu, fs / MS, fu / MU)
    h = ca.vertcat(fs / MS, zs - zu)  # body acceleration (rho 0), deflection (rho 2)
    return ControlAffineSystem.from_dynamics(x, u, rhs, h, q)


def hand(xe: np.ndarray, q: float) -> dict[str, float]:
    zs, zu, vs, vu, f = xe
    a_s = (-K * (zs - zu) - C * (vs - vu) + f) / MS
    a_u = (K * (zs - zu) + C * (vs - vu) - f - KT * (zu - q)) / MU
    jerk_s = (-K * (vs - vu) - C * (a_s - a_u)) / MS  # L_f of z̈_s (v = 0)
    return {"acc": a_s, "lf_acc": jerk_s, "lg_acc": 1.0 / MS,
            "defl": zs - zu, "lf_defl": vs - vu, "lf2_defl": a_s - a_u,
            "lglf2_defl": 1.0 / MS + 1.0 / MU}


def test_relative_degrees_grow_by_one() -> None:
    sys0 = quarter_car()
    ext = dynamic_extension(sys0)
    assert relative_degrees(sys0) == (0, 2)
    assert relative_degrees(ext) == (1, 3)
    assert (ext.n_x, ext.n_u, ext.n_p) == (5, 1, 1)


def test_extended_lie_derivatives_equal_the_hand_derivation() -> None:
    ext = dynamic_extension(quarter_car())
    lie = lie_derivatives(ext, 3)
    fun = ca.Function("lie", [ext.x, ext.p],
                      [lie.lf[0], lie.lf[1], lie.lf[2], lie.lglf[0], lie.lglf[2]])
    rng = np.random.default_rng(1)
    for _ in range(20):
        xe = rng.uniform(-1, 1, 5) * np.array([0.05, 0.02, 0.5, 1.0, 2000.0])
        q = float(rng.uniform(-0.03, 0.03))
        h0, h1, h2, lg0, lg2 = (np.asarray(v, float).ravel() for v in fun(xe, q))
        want = hand(xe, q)
        # same arithmetic up to ordering: relative 1e-12 of each quantity's scale
        assert h0 == pytest.approx([want["acc"], want["defl"]], rel=1e-12, abs=1e-12)
        assert h1 == pytest.approx([want["lf_acc"], want["lf_defl"]], rel=1e-12, abs=1e-12)
        assert h2[1] == pytest.approx(want["lf2_defl"], rel=1e-12, abs=1e-12)
        assert lg0[0] == pytest.approx(want["lg_acc"], rel=1e-14)  # acc: rho 1
        assert lg0[1] == 0.0 and lg2[1] == pytest.approx(want["lglf2_defl"], rel=1e-14)


def test_extended_dynamics_matches_the_extended_system() -> None:
    sys0 = quarter_car()
    plant = ca.Function("p", [sys0.x, sys0.u, sys0.p], [sys0.f + ca.mtimes(sys0.g, sys0.u)])
    ext = dynamic_extension(sys0)
    pe = extended_dynamics(plant)
    direct = ca.Function("d", [ext.x, ext.u, ext.p], [ext.f + ca.mtimes(ext.g, ext.u)])
    rng = np.random.default_rng(2)
    for _ in range(5):
        xe, v, q = rng.normal(size=5), rng.normal(size=1), rng.normal(size=1)
        assert np.allclose(np.asarray(pe(xe, v, q)), np.asarray(direct(xe, v, q)),
                           rtol=1e-14, atol=1e-12)


def test_error_dynamics_of_the_extended_channels_are_hurwitz() -> None:
    law = derive_rmpc(dynamic_extension(quarter_car()), 0.02, 0, Q=[1.0, 1e4], R=1e-12)
    assert law.relative_degrees == (1, 3)
    assert law.hurwitz
    for rho, roots in zip(law.relative_degrees, law.error_roots, strict=True):
        k = chen_gains(rho, 0, 0.02)
        # companion roots against numpy's polynomial roots of s^rho + K_{rho-1} s^.. + K_0
        want = np.sort_complex(np.roots(np.concatenate([[1.0], k[::-1]])))
        assert np.allclose(np.sort_complex(roots), want, rtol=1e-9)
        assert np.all(roots.real < 0)
    assert law.error_roots[0][0].real == pytest.approx(-3.0 / (2 * 0.02), rel=1e-12)


def test_bad_input_is_refused() -> None:
    with pytest.raises(ParameterError):
        dynamic_extension("not a system")  # type: ignore[arg-type]
    with pytest.raises(ParameterError):
        x = ca.SX.sym("x")
        extended_dynamics(ca.Function("f", [x], [2 * x]))
