"""The ideal-actuator rows of ``ehas compare`` reproduced by a second route.

Route 1 is the product: :func:`ehas.studies.run_one` (the controller block composed by
``build_controller``, the simulator's compiled RK4 loop at 0.1 ms with the law at 1 ms,
the plant's recorded signals, :func:`ehas.studies.metrics_of`).

Route 2 is written here: the linear car ``FullCar(p.vehicle).linear()`` (ẋ = Ax + BU + Eq,
outputs C, D_u) discretised exactly by ``scipy.signal.cont2discrete`` (zero-order hold over
each 0.1 ms plant step, road at the step's midpoint as in the simulator), the law replaced by
its CasADi Jacobians at rest (U = K_x x + K_q q, held over the 1 ms tick), recorded signals
from C, D_u and the tyre loads k_t(q − z_u) of the parameter table.

For an ideal actuator the small-angle car and these four laws are linear, so the two routes
differ only by RK4's truncation error at h = 0.1 ms (ω h ≤ 0.1 for the fastest closed-loop
mode: local error (ωh)⁵/120 ≈ 1e-7 of a step, measured 1e-10 relative on the signals);
every metric must agree to 1e-7 relative.  A wrong sign or factor anywhere in the
simulator, the block composition, the recording or the metrics shows as O(1).
"""

from __future__ import annotations

import re
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.signal import cont2discrete

from ehas.metrics import percent_change, ride_metrics
from ehas.models.vehicle import FullCar
from ehas.solvers.integrate import controller_law
from ehas.studies import StudyConfig, build_controller, make_road, run_one

RTOL = 1e-7
"""Relative agreement of every metric (module docstring)."""

DURATION = 1.5  # s of the bump run: the front and rear axles cross the bump at 20 km/h

LINEAR_LAWS = ("passive", "skyhook@ideal", "lqr@ideal")
"""The ideal-actuator rows whose laws are static and linear (rmpc@ideal adapts its FLS
weights, qp-mpc@ideal saturates, and the default rmpc-nominal is now the force-rate design
with held-force states: not reproduced by this static-gain route)."""


@pytest.fixture(scope="module")
def config() -> StudyConfig:
    return StudyConfig()


def _linear_route(name: str, scenario: str, config: StudyConfig, n_ticks: int
                  ) -> dict[str, float | None]:
    p = config.params
    lin = FullCar(p.vehicle).linear()
    h, dt = config.plant_dt, config.control_dt
    n_sub = int(round(dt / h))
    ad, bed, *_ = cont2discrete((lin.A, np.hstack([lin.B, lin.E]), np.eye(14),
                                 np.zeros((14, 8))), h, method="zoh")
    bd, ed = bed[:, :4], bed[:, 4:]
    ctrl, plant = build_controller(name, config)
    law = controller_law(ctrl, plant)
    c, x, q = ca.SX.sym("c", law.size1_in(0)), ca.SX.sym("x", 14), ca.SX.sym("q", 4)
    _, u = law(c, x, q)
    jac = ca.Function("law_jacobians", [c, x, q], [ca.jacobian(u, x), ca.jacobian(u, q), u])
    kx, kq, u0 = (np.asarray(m) for m in jac(np.zeros(law.size1_in(0)), 0, 0))
    assert np.all(u0 == 0.0)  # no force at rest on a flat road
    is_bump = scenario == "bump"
    speed = config.bump_speed_kmh if is_bump else config.iso_speed_kmh
    road = make_road(scenario, p, speed_kmh=speed, duration=n_ticks * dt + 0.01,
                     seed=config.seed, dt=h)
    k = np.arange(n_ticks)[:, None]
    j = np.arange(n_sub)[None, :]
    q_mid = np.asarray(road.at((k * dt + (j + 0.5) * h).reshape(-1))).reshape(n_ticks, n_sub, 4)
    q_now = np.asarray(road.at(np.arange(n_ticks) * dt)).reshape(n_ticks, 4)
    xs, us = np.zeros((n_ticks, 14)), np.zeros((n_ticks, 4))
    # the simulator starts from the static equilibrium on the road at t = 0 (zero force):
    # A x0 + E q(0) = 0 (the bump starts on a flat road, x0 = 0)
    xk = -np.linalg.solve(lin.A, lin.E @ q_now[0])
    for i in range(n_ticks):
        xs[i] = xk
        us[i] = kx @ xk + kq @ q_now[i]
        for jj in range(n_sub):
            xk = ad @ xk + bd @ us[i] + ed @ q_mid[i, jj]
    body_acc = xs @ lin.C[:3].T + us @ lin.D_u[:3].T + q_now @ lin.D_q[:3].T
    strokes = xs @ lin.C[3:].T
    tyre = np.asarray(p.vehicle.tyre_stiffness) * (q_now - xs[:, 3:7])
    return ride_metrics(np.arange(n_ticks) * dt, body_acc, strokes, tyre,
                        np.asarray(p.vehicle.static_tyre_loads()), us)


@pytest.mark.parametrize("name", LINEAR_LAWS)
def test_ideal_bump_row_matches_the_linear_closed_loop(name: str, config: StudyConfig) -> None:
    run = run_one(name, "bump", config, duration=DURATION)
    n = run.result.time.size
    want = _linear_route(name, "bump", config, n)
    got = run.metrics
    compared = 0
    for key, value in want.items():
        if key.startswith("control_step") or value is None:
            continue
        assert got[key] == pytest.approx(value, rel=RTOL, abs=1e-9), (name, key)
        compared += 1
    assert compared >= 12
    # the row is not trivially zero: the bump moves the body
    assert got["peak_heave_acc"] > 0.5 and got["max_stroke"] > 0.01


def test_ideal_iso_row_matches_the_linear_closed_loop(config: StudyConfig) -> None:
    # the random road too (1 s of ISO-C at 72 km/h; the seed is the study's)
    run = run_one("lqr@ideal", "iso-C", config, duration=1.0)
    want = _linear_route("lqr@ideal", "iso-C", config, run.result.time.size)
    for key in ("rms_heave_acc", "rms_pitch_acc", "rms_roll_acc", "max_stroke",
                "rms_tyre_load_ratio", "max_actuator_force", "iso2631_awz"):
        assert run.metrics[key] == pytest.approx(want[key], rel=RTOL), key


# --------------------------------------------------------------------------------------------
# The README's ideal-actuator bump column, pinned to the runs
# --------------------------------------------------------------------------------------------

README = Path(__file__).resolve().parents[2] / "README.md"


def _readme_ideal_bump(controller: str) -> tuple[float, float, float]:
    """(heave, pitch, roll) peak change [%] of the README comparison table's "bump, ideal"
    column for ``controller``."""
    for line in README.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and cells[0] == f"`{controller}`":
            nums = re.findall(r"[−-]?\d+\.\d", cells[2])
            return tuple(float(n.replace("−", "-")) for n in nums)  # type: ignore[return-value]
    raise AssertionError(f"README comparison table has no row for {controller}")


@pytest.mark.parametrize("controller", ["lqr", "rmpc-nominal"])
def test_readme_ideal_bump_figures_are_the_runs(controller: str, config: StudyConfig) -> None:
    """The README prints one decimal: each figure within 0.05 percentage points of the run
    (the full bump duration of the study, as ``ehas compare``)."""
    want = _readme_ideal_bump(controller)
    run = run_one(f"{controller}@ideal", "bump", config).metrics
    ref = run_one("passive", "bump", config).metrics
    got = [percent_change(run[f"peak_{k}_acc"], ref[f"peak_{k}_acc"])
           for k in ("heave", "pitch", "roll")]
    assert got == pytest.approx(list(want), abs=0.05 + 1e-9)
