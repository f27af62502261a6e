"""Benchmark of the compiled closed-loop simulator (ehas.solvers.integrate); prints JSON.

Workload: a 10 s bump run of the nonlinear EH plant (22 states, RK4 at 0.1 ms) with
skyhook through the force loop (``for_plant(Skyhook(p), Plant(p, "eh"))``) on
``bump_road(20/3.6, 10.0, 1e-4, wheelbase)``, controller at 1 kHz.

Measured:

- ``compile``: the first run with an empty cache (``EHAS_CACHE_DIR`` set to a fresh
  temporary directory): C generation + compilation [s], and the wall time of that run;
- ``compiled``: the wall and CPU time of a second run (library from the cache) and the
  real-time factors, simulated seconds per wall (CPU) second;
- ``solve_ivp``: the same closed loop through ``scipy.integrate.solve_ivp`` (RK45,
  rtol 1e-6, atol ``state_scales(plant) * 1e-6``) on the same right-hand side
  (``plant.dynamics()`` called from Python), integrated tick by tick with the controller
  law evaluated at every 1 ms sample and held (ZOH); its wall time, the speed ratio, and
  the largest difference of the two trajectories in units of the state scales (the
  solve_ivp loop gives the law the road at the sample time t_k; the compiled loop gives it
  the road at t_k + plant_dt/2, which accounts for most of that difference);
- ``memory``: the peak resident set size of a 60 s run, measured in a fresh subprocess
  with ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` (Linux: KiB), together with the RSS
  of the same subprocess after the imports, so that the simulation's own share shows.

Targets (reported, not enforced): >= 100x real time compiled, >= 20x faster than
solve_ivp, compile <= 10 s, peak memory of a 60 s run <= 500 MB.

Usage: ``python benchmarks/bench_simulate.py [--ivp-duration S] [--memory-duration S]``.
Progress goes to stderr; stdout carries only JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

__all__ = ["main"]

SPEED = 20.0 / 3.6      # bump crossing speed [m/s]
DURATION = 10.0         # run length [s]
ROAD_DT = 1e-4          # road sample step [s]

_MEMORY_SCRIPT = """
import resource, sys, json
import numpy as np
from ehas.design.fullcar.baselines import Skyhook
from ehas.design.fullcar.force_loop import for_plant
from ehas.models.params import load_preset
from ehas.models.plant import Plant
from ehas.models.road import bump_road
from ehas.solvers.integrate import simulate
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
p = load_preset("seed")
plant = Plant(p, "eh")
duration = float(sys.argv[1])
road = bump_road(20.0 / 3.6, duration, 1e-4, p.vehicle.wheelbase)
res = simulate(plant, for_plant(Skyhook(p), plant), road)
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"rss_after_imports_kib": before, "peak_rss_kib": after,
                  "ticks": int(res.time.size)}))
"""


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _solve_ivp_run(plant, controller, road, duration: float) -> tuple[float, object]:
    """The closed loop through solve_ivp, tick by tick with ZOH; returns (wall, states)."""
    import numpy as np
    from scipy.integrate import solve_ivp

    from ehas.solvers.integrate import controller_law, state_scales

    f = plant.dynamics()
    law = controller_law(controller)
    control_dt = controller.sample_time
    heights = np.asarray(road.heights)
    t_road = np.asarray(road.time)
    road_dt = float(t_road[1] - t_road[0])

    def road_at(t: float):
        # Linear interpolation on the uniform road grid (same interpolant as road.at).
        k = min(max(int(t / road_dt), 0), t_road.size - 2)
        w = (t - t_road[k]) / road_dt
        return (1.0 - w) * heights[k] + w * heights[k + 1]

    atol = state_scales(plant) * 1e-6
    n_ticks = int(round(duration / control_dt))
    x = plant.equilibrium(road_at(0.0))
    c = controller.initial_state()
    states = np.empty((n_ticks, plant.n_states))
    start = time.perf_counter()
    for k in range(n_ticks):
        t0 = k * control_dt
        states[k] = x
        c_next, u = law(c, x, road_at(t0))
        c = np.array(c_next, float).ravel()
        u = np.array(u, float).ravel()

        def rhs(t, y, u=u):
            return np.array(f(y, u, road_at(t))).ravel()

        sol = solve_ivp(rhs, (t0, t0 + control_dt), x, method="RK45", rtol=1e-6, atol=atol)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed at t = {t0:.4f} s: {sol.message}")
        x = sol.y[:, -1]
    return time.perf_counter() - start, states


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ivp-duration", type=float, default=DURATION,
                        help="simulated seconds of the solve_ivp run (default 10)")
    parser.add_argument("--memory-duration", type=float, default=60.0,
                        help="simulated seconds of the memory run (default 60)")
    args = parser.parse_args(argv)

    cache = tempfile.mkdtemp(prefix="ehas-bench-cache-")
    os.environ["EHAS_CACHE_DIR"] = cache

    import casadi as ca
    import numpy as np

    from ehas.design.fullcar.baselines import Skyhook
    from ehas.design.fullcar.force_loop import for_plant
    from ehas.models.params import load_preset
    from ehas.models.plant import Plant
    from ehas.models.road import bump_road
    from ehas.solvers.integrate import simulate, state_scales

    params = load_preset("seed")
    plant = Plant(params, "eh")
    road = bump_road(SPEED, DURATION, ROAD_DT, params.vehicle.wheelbase)

    _log("run 1 (empty cache, compiles) ...")
    t = time.perf_counter()
    first = simulate(plant, for_plant(Skyhook(params), plant), road)
    first_wall = time.perf_counter() - t
    _log(f"run 1 done in {first_wall:.2f} s ({first.meta['compile']})")

    _log("run 2 (cached library) ...")
    t, cpu = time.perf_counter(), time.process_time()
    second = simulate(plant, for_plant(Skyhook(params), plant), road)
    second_wall = time.perf_counter() - t
    second_cpu = time.process_time() - cpu
    _log(f"run 2 done in {second_wall:.2f} s")
    same = float(np.max(np.abs(first.states - second.states)))

    _log(f"solve_ivp run ({args.ivp_duration:g} s simulated) ...")
    cpu = time.process_time()
    ivp_wall, ivp_states = _solve_ivp_run(plant, for_plant(Skyhook(params), plant), road,
                                          args.ivp_duration)
    ivp_cpu = time.process_time() - cpu
    n = ivp_states.shape[0]
    scales = state_scales(plant)
    ivp_diff = float(np.max(np.abs(ivp_states - second.states[:n]) / scales))
    _log(f"solve_ivp done in {ivp_wall:.2f} s")
    compiled_per_second = second_wall / DURATION
    ivp_per_second = ivp_wall / args.ivp_duration

    _log(f"memory run ({args.memory_duration:g} s simulated, subprocess) ...")
    proc = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT, str(args.memory_duration)],
                          capture_output=True, text=True, env=dict(os.environ), check=True)
    mem = json.loads(proc.stdout.strip().splitlines()[-1])
    _log("memory run done")

    report = {
        "workload": {"plant": plant.name, "states": plant.n_states, "controller":
                     second.controller, "plant_dt_s": second.meta["plant_dt"],
                     "control_dt_s": second.meta["control_dt"], "duration_s": DURATION,
                     "road": road.description},
        "compile": {"mode": first.meta["compile"],
                    "compile_seconds": first.meta["compile_seconds"],
                    "first_run_wall_s": first_wall, "target_s": 10.0,
                    "meets_target": first.meta["compile_seconds"] <= 10.0},
        "compiled": {"mode": second.meta["compile"], "wall_s": second_wall,
                     "loop_wall_s": second.meta["wall_time"],
                     "real_time_factor": DURATION / second_wall, "target_rtf": 100.0,
                     "cpu_s": second_cpu, "real_time_factor_cpu": DURATION / second_cpu,
                     "meets_target": DURATION / second_wall >= 100.0,
                     "rerun_max_abs_difference": same, "clip_count": second.clip_count},
        "solve_ivp": {"method": "RK45", "rtol": 1e-6, "atol": "state_scales * 1e-6",
                      "duration_s": args.ivp_duration, "wall_s": ivp_wall,
                      "real_time_factor": args.ivp_duration / ivp_wall, "cpu_s": ivp_cpu,
                      "speed_ratio_compiled_vs_ivp": ivp_per_second / compiled_per_second,
                      "target_ratio": 20.0,
                      "meets_target": ivp_per_second / compiled_per_second >= 20.0,
                      "max_state_difference_in_scales": ivp_diff},
        "memory": {"method": "resource.getrusage(RUSAGE_SELF).ru_maxrss in a subprocess",
                   "duration_s": args.memory_duration,
                   "rss_after_imports_mb": mem["rss_after_imports_kib"] / 1024.0,
                   "peak_rss_mb": mem["peak_rss_kib"] / 1024.0, "target_mb": 500.0,
                   "meets_target": mem["peak_rss_kib"] / 1024.0 <= 500.0,
                   "ticks": mem["ticks"]},
        "meta": {"python": platform.python_version(), "casadi": ca.__version__,
                 "numpy": np.__version__, "machine": platform.machine(),
                 "cpus": os.cpu_count(), "load_average": os.getloadavg(),
                 "cache_dir": cache,
                 "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())},
    }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
