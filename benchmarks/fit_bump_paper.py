"""Fit of the ``bump-paper`` geometry to the passive peaks of the seed paper's Table 4.

The paper's bump test is a vehicle test whose bump geometry is not given; its passive peaks
are 2.375 m/s² (heave), 2.759 rad/s² (pitch) and 2.090 rad/s² (roll).  This script finds a
triangular bump per track (left height, right height, common length, distance from the
left to the right bump) crossed at the study's bump speed (20 km/h) whose passive peaks
match them, on an exact discretisation of the linear passive car (the simulator's passive
car is that linear model; the plant discretised by the matrix exponential at the
simulator's 0.1 ms, the road held at each step's midpoint, peaks read at the 1 kHz ticks,
as :func:`ehas.solvers.integrate.simulate` records them).

Method: the response is linear in the two heights, so for a given length and offset the two
unit responses (one per track) are simulated once and the heights are fitted by least
squares on the log peak ratios; an outer Nelder–Mead moves length and offset from the best
point of a coarse grid.  The fitted point is then run through the simulator
(:func:`ehas.studies.run_one`) and the script prints both.  The geometry is not unique (see
``docs/design/rmpc-paper.md``): the grid's other solutions within 10 % are printed too.

Usage: ``python benchmarks/fit_bump_paper.py [--no-verify]``; prints JSON (~1 min).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import scipy.linalg as sla
from scipy.optimize import least_squares, minimize

from ehas.models.params import DEFAULT_PRESET, load_preset
from ehas.models.road import BumpTest
from ehas.models.vehicle import FullCar

__all__ = ["TABLE4_PASSIVE", "PassiveBumpModel", "fit", "main"]

TABLE4_PASSIVE = (2.375, 2.759, 2.090)
"""Passive peaks of the paper's Table 4: heave [m/s²], pitch [rad/s²], roll [rad/s²]."""

PLANT_DT = 1e-4
SUB = 10
DURATION = 3.0
SPEED_KMH = 20.0
START = 2.0
MIN_LENGTH = 0.3
"""Shortest bump considered [m]: shorter ones fit too (0.16 m fits to 0.3 %), but a point
contact sees them as sharper than a real tyre would."""


class PassiveBumpModel:
    """Peaks of the linear passive car's body accelerations on a two-track bump."""

    def __init__(self, params_name: str = DEFAULT_PRESET) -> None:
        params = load_preset(params_name)
        self.wheelbase = params.vehicle.wheelbase
        lin = FullCar(params.vehicle).linear()
        n = 14
        big = np.zeros((n + 4, n + 4))
        big[:n, :n], big[:n, n:] = lin.A, lin.E
        e = sla.expm(big * PLANT_DT)
        self.ad, self.ed, self.c = e[:n, :n], e[:n, n:], lin.C[:3]

    def unit_responses(self, length: float, offset: float,
                       speed_kmh: float = SPEED_KMH) -> tuple[np.ndarray, np.ndarray]:
        """Body accelerations at the ticks for a unit-height bump on each track alone."""
        out = []
        for left, right in ((1.0, 0.0), (0.0, 1.0)):
            road = BumpTest(height=left, right_height=right, length=length, right_offset=offset,
                            speed=speed_kmh / 3.6, start_distance=START,
                            duration=DURATION + 0.01).generate(PLANT_DT, self.wheelbase)
            t = np.arange(int(round(DURATION / PLANT_DT))) * PLANT_DT
            drive = np.asarray(road.at(t + 0.5 * PLANT_DT)) @ self.ed.T
            x = np.zeros(14)
            acc = np.empty((t.size // SUB, 3))
            for k in range(t.size):
                if k % SUB == 0:
                    acc[k // SUB] = self.c @ x
                x = self.ad @ x + drive[k]
            out.append(acc)
        return out[0], out[1]

    def peaks(self, left: float, right: float, length: float, offset: float) -> np.ndarray:
        a_l, a_r = self.unit_responses(length, offset)
        return np.max(np.abs(left * a_l + right * a_r), axis=0)


def _heights(a_l: np.ndarray, a_r: np.ndarray) -> tuple[np.ndarray, float]:
    target = np.asarray(TABLE4_PASSIVE)

    def res(h: np.ndarray) -> np.ndarray:
        return np.log(np.max(np.abs(h[0] * a_l + h[1] * a_r), axis=0) / target)

    best = None
    for h0 in ([0.03, 0.03], [0.03, 0.01], [0.01, 0.03]):
        r = least_squares(res, h0, bounds=([0.0, 0.0], [0.2, 0.2]))
        if best is None or r.cost < best.cost:
            best = r
    return best.x, float(np.max(np.abs(np.exp(res(best.x)) - 1.0)))


def fit(model: PassiveBumpModel) -> dict[str, object]:
    """Grid over (length, offset), then Nelder–Mead on both; heights by least squares."""
    grid = []
    for length in (0.3, 0.5, 0.8):
        for offset in (0.0, 0.5, 1.0, model.wheelbase):
            h, err = _heights(*model.unit_responses(length, offset))
            grid.append({"length": length, "right_offset": offset, "left_height": h[0],
                         "right_height": h[1], "worst_relative_error": err})
    start = min(grid, key=lambda g: g["worst_relative_error"])

    def outer(v: np.ndarray) -> float:
        length, offset = float(v[0]), float(v[1])
        if not (MIN_LENGTH <= length <= 2.0 and -3.0 <= offset <= 3.0):
            return 10.0
        return _heights(*model.unit_responses(length, offset))[1]

    res = minimize(outer, [start["length"], start["right_offset"]], method="Nelder-Mead",
                   options={"maxfev": 40, "initial_simplex": [
                       [start["length"], start["right_offset"]],
                       [start["length"] * 1.3, start["right_offset"]],
                       [start["length"], start["right_offset"] + 0.2]]})
    length, offset = float(res.x[0]), float(res.x[1])
    h, err = _heights(*model.unit_responses(length, offset))
    return {"best": {"left_height": float(h[0]), "right_height": float(h[1]), "length": length,
                     "right_offset": offset, "speed_kmh": SPEED_KMH, "start_distance": START,
                     "worst_relative_error": err,
                     "peaks": model.peaks(h[0], h[1], length, offset).tolist()},
            "grid_within_10_percent": [g for g in grid if g["worst_relative_error"] <= 0.1]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-verify", action="store_true", help="skip the simulator run")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    out = fit(PassiveBumpModel())
    out["fit_seconds"] = time.perf_counter() - t0
    out["table4_passive"] = TABLE4_PASSIVE
    out["loadavg"] = os.getloadavg()
    if not args.no_verify:
        from ehas.models.road import PAPER_BUMP
        from ehas.studies import StudyConfig, run_one

        m = run_one("passive", "bump-paper", StudyConfig()).metrics
        peaks = [m["peak_heave_acc"], m["peak_pitch_acc"], m["peak_roll_acc"]]
        out["shipped_geometry"] = {k: getattr(PAPER_BUMP, k) for k in (
            "height", "right_height", "length", "right_offset", "start_distance")}
        out["simulator_passive_peaks_shipped"] = peaks
        out["simulator_relative_errors"] = [p / t - 1.0 for p, t in zip(peaks, TABLE4_PASSIVE,
                                                                         strict=True)]
    json.dump(out, sys.stdout, indent=1, default=float)
    print()
    return 0 if math.isfinite(out["best"]["worst_relative_error"]) else 1  # type: ignore[index]


if __name__ == "__main__":
    raise SystemExit(main())
