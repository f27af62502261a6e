"""Why the Lyapunov constants of the force-rate RMPC's ρ = 3 channels are vacuous (measured).

For the default check configuration (``ehas check``'s design, robust law, road-blind) this
evaluates, per output channel, with the check's own residual sampling and trajectory run:
the constants c₁, c₂ of :func:`ehas.design.lyapunov.lyapunov_bound`, the pieces of c₂, ε̄
and δ̄, the eigenvalue range of Q_L, the coordinate-free decay rate (the smallest
generalised eigenvalue of the pencil (Q₀, Q_L), which bounds ê^TQ₀ê ≥ μ ê^TQ_Lê in any
coordinates), and the largest V along the nominal trajectory run.  Twice: with the law's
Q₀,ᵢ = Qᵢ I (shipped) and with the time-scaled Q₀,ᵢ = Qᵢ diag(1, T², …, T^(2ρ−2)) (T the
horizon), which balances the units of [e, ė, ë].

Usage: ``python benchmarks/lyapunov_rmpc_paper.py`` (~1 min); prints JSON.  Results in
``docs/design/rmpc-paper.md`` §3a.
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np
from scipy.linalg import eigh

import ehas.design.lyapunov as lyap
from ehas.checks import CheckSettings, build_design, load_check_config, road_blind
from ehas.design.fullcar.rmpc import body_velocity_inputs
from ehas.design.fullcar.rmpc_paper import channel_view
from ehas.design.fuzzy import build_robust_law

__all__ = ["channel_figures", "main"]


def channel_figures(law, plant, region, settings: CheckSettings, dt: float  # noqa: ANN001
                    ) -> list[dict[str, object]]:
    """Per-channel constants and the largest V along the check's nominal run."""
    res = lyap.estimate_residual(law, plant, region, n_fit=settings.n_samples,
                                 n_check=settings.n_samples, seed=settings.seed)
    bound = lyap.lyapunov_bound(law, res)
    x0 = np.zeros(law.nominal.n_x)
    x0[:3] = settings.trajectory_x0
    traj = lyap.simulate_closed_loop(law, plant, x0, settings.trajectory_duration, dt=dt,
                                     p=np.asarray(settings.trajectory_road))
    v_max = lyap.lyapunov_values(law, bound, traj).max(axis=0)
    out = []
    for i, ch in enumerate(bound.channels):
        ev = np.linalg.eigvalsh(ch.QL)
        out.append({"c1": ch.c1, "c2": ch.c2, "c2_over_c1": ch.c2 / ch.c1,
                    "generalised_rate": float(eigh(ch.Q0, ch.QL, eigvals_only=True)[0]),
                    "QL_eig_min": float(ev[0]), "QL_eig_max": float(ev[-1]),
                    "eps_bar": float(res.eps_bar[i]), "delta_bar": float(res.delta_bar[i]),
                    "c2_terms": ch.terms, "V_max": float(v_max[i])})
    return out


def main() -> int:
    cfg = load_check_config(None)
    settings = CheckSettings()
    dm = build_design(cfg, settings)
    ctrl = dm.controller
    plant = dm.plant(cfg.params, None)
    dt = cfg.study.control_dt
    out: dict[str, object] = {"shipped": channel_figures(dm.law, plant, dm.region, settings,
                                                         dt)}
    view = channel_view(ctrl.rmpc.law, ctrl.channels)
    T = ctrl.design.horizon
    q = np.asarray(view.Q).diagonal()
    q0 = [qi * np.diag([T ** (2 * k) for k in range(rho)])
          for qi, rho in zip(q, view.relative_degrees, strict=True)]
    scaled = road_blind(build_robust_law(view, ctrl.fuzzy, fls_inputs=body_velocity_inputs,
                                         dt=ctrl.sample_time, Q0=q0))
    out["time_scaled_Q0"] = channel_figures(scaled, plant, dm.region, settings, dt)
    out["loadavg"] = os.getloadavg()
    json.dump(out, sys.stdout, indent=1, default=float)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
