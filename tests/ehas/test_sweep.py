"""The sweep engine, store, Monte Carlo and Pareto fronts (ehas.sweep).

Runs are tiny: the bump at 40 km/h (front wheels on the bump at 0.18 s) for 0.3 s, on the
CasADi VM (no compile), so a task takes ~0.1-0.3 s.  One LocalCluster (2 workers,
127.0.0.1, 1 GiB each) is shared by the distributed tests.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ehas.cli import main
from ehas.studies import StudyConfig
from ehas.sweep.engine import run_tasks
from ehas.sweep.pareto import non_dominated
from ehas.sweep.space import ParameterBox
from ehas.sweep.store import RecordStore
from ehas.sweep.task import Task, run_task

STUDY = StudyConfig(bump_duration=0.3, bump_speed_kmh=40.0, compile="vm")


def small_tasks(n: int = 3, study: StudyConfig = STUDY) -> list[Task]:
    box = ParameterBox(seed=3)
    rows = box.sample(n)
    return [Task(c, "bump", 0, i, tuple(zip(box.names, map(float, r), strict=True)), (),
                 study) for c in ("passive", "skyhook") for i, r in enumerate(rows)]


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                     dashboard_address="127.0.0.1:0", memory_limit="1GiB")
    try:
        yield c
    finally:
        c.close(timeout=30)


def _killing_runner(task: Task, marker_path: str) -> dict:
    """Kill the worker process the first time it meets sample 1 of skyhook."""
    marker = Path(marker_path)
    if task.controller == "skyhook" and task.sample == 1 and not marker.exists():
        marker.write_text("killed")
        os._exit(17)
    return run_task(task)


def test_serial_equals_distributed_record_by_record(tmp_path, cluster) -> None:
    # On the sweeps' default route, native code, from a fresh cache folder that the serial
    # run and the workers share: two designs (passive, skyhook) x three cars compile two
    # libraries per design (the loop chunk, the law alone), once; the workers compile none.
    from distributed import Client

    cache = tmp_path / "cache"
    cache.mkdir(mode=0o700)
    old = os.environ.get("EHAS_CACHE_DIR")
    tasks = small_tasks(study=STUDY.replace(compile="native"))
    serial, dist = RecordStore(tmp_path / "s"), RecordStore(tmp_path / "d")
    with Client(cluster) as client:
        try:
            os.environ["EHAS_CACHE_DIR"] = str(cache)
            client.run(lambda: os.environ.__setitem__("EHAS_CACHE_DIR", str(cache)))
            a = run_tasks(tasks, serial, workers=0, progress=False)
            compiled_serially = sorted(cache.glob("*.so"))
            b = run_tasks(tasks, dist, scheduler=cluster.scheduler_address, progress=False)
        finally:
            if old is None:
                os.environ.pop("EHAS_CACHE_DIR", None)
            else:
                os.environ["EHAS_CACHE_DIR"] = old
            client.run(lambda: os.environ.pop("EHAS_CACHE_DIR", None) if old is None
                       else os.environ.__setitem__("EHAS_CACHE_DIR", old))
    assert a.as_dict() == b.as_dict() == {"done": 6, "failed": 0, "skipped": 0}
    assert len(compiled_serially) == 4 and sorted(cache.glob("*.so")) == compiled_serially
    ra, rb = serial.records(), dist.records()
    assert [r["key"] for r in ra] == [r["key"] for r in rb]
    for x, y in zip(ra, rb, strict=True):
        assert x == y  # every column, floats compared exactly
    # the records are real runs: the bump moves the body (passive peak heave > 0.5 m/s²)
    assert all(r["peak_heave_acc"] > 0.5 for r in ra)
    # and each car is its own: the three skyhook cars give three different peaks
    assert len({r["peak_heave_acc"] for r in ra if r["controller"] == "skyhook"}) == 3


@pytest.mark.parametrize("chunk", [None, 3])  # adaptive (first chunks of one run), three
def test_killed_worker_task_is_retried_and_every_record_present(tmp_path, cluster, by_value,
                                                                 chunk) -> None:
    # The marker's path travels with the runner, not in the workers' environment: a worker
    # the nanny restarted after the previous case's kill would not have a variable set by
    # client.run if it registered after that call (seen under load: the kill never came).
    marker = tmp_path / "marker"
    runner = functools.partial(_killing_runner, marker_path=str(marker))
    tasks = small_tasks()
    store = RecordStore(tmp_path / "k")
    stats = run_tasks(tasks, store, scheduler=cluster.scheduler_address,
                      progress=False, runner=runner, chunk=chunk)
    assert marker.read_text() == "killed"  # a worker really died mid-sweep
    assert stats.as_dict() == {"done": 6, "failed": 0, "skipped": 0}
    assert store.keys() == {t.key for t in tasks}


def test_resume_skips_exactly_the_finished_keys(tmp_path) -> None:
    tasks = small_tasks(2)
    store = RecordStore(tmp_path / "r")
    first = run_tasks(tasks, store, workers=0, progress=False, stop_after=3)
    assert first.done == 3
    finished = store.keys()
    ran: list[str] = []

    def runner(task: Task) -> dict:
        ran.append(task.key)
        return run_task(task)

    second = run_tasks(tasks, store, workers=0, progress=False, runner=runner)
    assert second.as_dict() == {"done": 1, "failed": 0, "skipped": 3}
    assert set(ran) == {t.key for t in tasks} - finished and len(ran) == 1
    third = run_tasks(tasks, store, workers=0, progress=False, runner=runner)
    assert third.as_dict() == {"done": 0, "failed": 0, "skipped": 4} and len(ran) == 1


def test_a_stopped_sweep_has_done_every_controller_evenly(tmp_path) -> None:
    """Submission is sample by sample: half the tasks done is half of each controller's
    (the controller-major order of the task list would have run passive alone)."""
    tasks = small_tasks(4)  # passive 0..3, then skyhook 0..3
    order: list[tuple[str, int]] = []

    def runner(task: Task) -> dict:
        order.append((task.controller, task.sample))
        rec = task.describe()
        rec.update(status="done", error="")
        return rec

    run_tasks(tasks, RecordStore(tmp_path / "r"), workers=0, progress=False, runner=runner,
              stop_after=4)
    assert order == [("passive", 0), ("skyhook", 0), ("passive", 1), ("skyhook", 1)]


@pytest.mark.parametrize("controller", ["lqr", "rmpc"])
def test_an_untuned_sweep_controller_is_the_one_compare_runs(controller) -> None:
    """On the nominal car, a Monte Carlo task and ``run_one`` (compare's route) give the
    same metrics: the sweep builds the registered, shipped controller (the force-rate
    paper RMPC, the tuned LQR weights), not a design of its own."""
    from ehas.studies import run_one

    box = ParameterBox(seed=3)
    nominal = tuple((name, 0.0) for name in box.names)
    record = run_task(Task(controller, "bump", 0, 0, nominal, (), STUDY))
    assert record["status"] == "done", record["error"]
    reference = run_one(controller, "bump", STUDY).metrics
    for name in ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc", "max_stroke"):
        assert record[name] == pytest.approx(reference[name], rel=1e-9, abs=1e-12), name


def test_store_survives_a_torn_write_and_compacts(tmp_path) -> None:
    store = RecordStore(tmp_path / "st")
    store.append([{"key": "a", "status": "done", "x": 1.0}])
    store.append([{"key": "b", "status": "failed", "error": "E"}])
    # a killed writer leaves only its temporary file, which readers ignore
    (store.path / ".part-dead.parquet.tmp").write_bytes(b"PAR1 torn")
    assert store.keys() == {"a", "b"}
    store.compact()
    assert len(list(store.path.glob("part-*.parquet"))) == 1
    recs = store.records()
    assert [r["key"] for r in recs] == ["a", "b"] and recs[0]["x"] == 1.0
    assert recs[1]["x"] is None


def test_diverging_sample_recorded_as_failed_with_its_error(tmp_path) -> None:
    # a hydraulic compliance 2e4 times the nominal puts an actuator mode beyond the
    # stability limit of RK4 at the 0.1 ms plant step: the run is refused before it starts
    # (ehas.budget's RK4 check; before it, the run ran away as a "controller" divergence)
    bad = Task("skyhook", "bump", 0, 7, (("bulk_modulus", 2e4 - 1.0),), (), STUDY)
    good = small_tasks(1)
    store = RecordStore(tmp_path / "f")
    stats = run_tasks([bad, *good], store, workers=0, progress=False)
    assert stats.as_dict() == {"done": 2, "failed": 1, "skipped": 0}
    rec = next(r for r in store.records() if r["key"] == bad.key)
    assert rec["status"] == "failed"
    assert rec["error"].startswith("ParameterError: study.plant_dt = 0.0001 s is outside "
                                   "RK4's stability region")
    assert rec["peak_heave_acc"] is None


def test_key_changes_with_every_input() -> None:
    t = small_tasks(1)[0]
    variants = [Task(t.controller, t.scenario, 1, t.sample, t.deviations, t.tuning, t.study),
                Task("skyhook", t.scenario, 0, t.sample, t.deviations, t.tuning, t.study),
                Task(t.controller, t.scenario, 0, t.sample,
                     ((t.deviations[0][0], t.deviations[0][1] + 1e-15),) + t.deviations[1:],
                     t.tuning, t.study),
                Task(t.controller, t.scenario, 0, t.sample, t.deviations, t.tuning,
                     t.study.replace(bump_duration=0.31))]
    assert len({t.key} | {v.key for v in variants}) == 5
    again = Task(t.controller, t.scenario, 0, 99, t.deviations, t.tuning, t.study)
    assert again.key == t.key  # the sample index is a label, not an input of the run


def test_pareto_front_of_a_toy_family_is_the_analytic_front() -> None:
    # family (x, y) in [0, 1]^2 with objectives f1 = x, f2 = 1 - sqrt(x) + y: for y > 0 the
    # point (x, 0) dominates, and along y = 0 f2 falls strictly as f1 rises, so the front is
    # exactly {y = 0}.  The sample holds every random x with y > 0 and with y = 0, so the
    # front of the sample is the analytic front restricted to it.
    rng = np.random.default_rng(5)
    xs = rng.uniform(0, 1, 100)
    x = np.concatenate([xs, xs, rng.choice(xs, 60)])
    y = np.concatenate([np.zeros(100), rng.uniform(1e-3, 1, 160)])
    f = np.column_stack([x, 1 - np.sqrt(x) + y])
    mask = non_dominated(f)
    np.testing.assert_array_equal(mask, y == 0)
    # a third objective that trades against the others brings dominated points back
    g = np.column_stack([f, -y])
    assert non_dominated(g).sum() > 100


def test_sampling_is_seeded_and_inside_the_box() -> None:
    a, b = ParameterBox(seed=4).sample(16), ParameterBox(seed=4).sample(16)
    np.testing.assert_array_equal(a, b)
    box = ParameterBox(method="lhs", seed=1)
    s = box.sample(32)
    lows = np.array([r[0] for r in box.ranges.values()])
    highs = np.array([r[1] for r in box.ranges.values()])
    assert np.all(s >= lows) and np.all(s <= highs)
    # LHS: each of the 32 strata of every parameter holds exactly one point
    for j in range(s.shape[1]):
        strata = np.floor((s[:, j] - lows[j]) / (highs[j] - lows[j]) * 32).astype(int)
        assert sorted(strata) == list(range(32))


@pytest.mark.parametrize("argv, name", [
    (["montecarlo", "--samples", "0"], "--samples"),
    (["montecarlo", "--samples", "x"], "--samples"),
    (["montecarlo", "--controllers", "nope"], "--controllers"),
    (["montecarlo", "--scenarios", "mars"], "--scenarios"),
    (["montecarlo", "--workers", "-1"], "--workers"),
    (["montecarlo", "--bump-duration", "-1", "--workers", "0"], "--bump-duration"),
    (["montecarlo", "--scheduler", "localhost:1", "--samples", "1"], "--scheduler"),
    (["pareto"], "--controllers"),
    (["pareto", "--controllers", "lqr", "--points", "0"], "--points"),
    (["pareto", "--controllers", "warp"], "--controllers"),
    (["pareto", "--controllers", "lqr", "--scenario", "moon"], "--scenario"),
])
def test_bad_arguments_exit_2_naming_the_argument(argv, name, capsys, tmp_path) -> None:
    code = main([*argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and name in err, err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_dask_scheduler_and_worker_processes_run_a_small_sweep(tmp_path, capsys) -> None:
    dask = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")
    assert dask, "the dask command line comes with dask[distributed]"
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "EHAS_CACHE_DIR": os.environ.get("EHAS_CACHE_DIR",
                                                          str(tmp_path / "cache"))}
    procs = []
    try:
        procs.append(subprocess.Popen(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
             "--no-dashboard", "--dashboard-address", "127.0.0.1:0"], env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        procs.append(subprocess.Popen(
            [dask, "worker", address, "--nworkers", "1", "--nthreads", "1",
             "--memory-limit", "1GiB", "--no-dashboard", "--dashboard-address",
             "127.0.0.1:0", "--host", "127.0.0.1"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(address, timeout="60s") as client:
            client.wait_for_workers(1, timeout=90)
        out = tmp_path / "mc"
        # 0.6 s at the default 20 km/h: the front wheels reach the bump (2 m ahead) at
        # 0.36 s; a shorter run sees a flat road and is refused before it starts
        code = main(["montecarlo", "--samples", "2", "--controllers", "skyhook",
                     "--bump-duration", "0.6", "--scheduler", address, "--out", str(out),
                     "--json", "--no-plots"])
        doc = json.loads(capsys.readouterr().out)
        assert code == 0
        assert doc["tasks"] == {"done": 4, "failed": 0, "skipped": 0}
        assert doc["store"] == str(out / "records.parquet")
        assert len(RecordStore(doc["store"]).keys()) == 4
    finally:
        for p in procs:
            p.terminate()
        deadline = time.monotonic() + 20
        for p in procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
    assert all(p.poll() is not None for p in procs)


def test_analysis_counts_limits_worst_case_and_rank_correlation() -> None:
    from ehas.sweep.montecarlo import analyse, wilson_interval

    # synthetic records: the stroke grows with the mass deviation, so the worst stroke is
    # the heaviest car and Spearman's rho of stroke with mass is exactly +1; strokes 0.09
    # and 0.10 break the 0.08 m limit (2 of 4); the force limit is A_p P_s of each car
    fmax = STUDY.params.hydraulics.max_force
    rows = []
    for i, (dm, stroke, force) in enumerate([(-0.2, 0.05, 0.5), (-0.1, 0.07, 0.5),
                                             (0.1, 0.09, 0.5), (0.2, 0.10, 1.01)]):
        base = {"key": f"k{i}", "scenario": "bump", "road_seed": 0, "sample": i,
                "status": "done", "error": "", "d_sprung_mass": dm,
                "max_tyre_unload_ratio": 1.0, "rms_tyre_load_ratio": 0.1,
                "min_pressure_margin": 1e6}
        rows.append({**base, "controller": "passive", "max_stroke": 0.03,
                     "max_actuator_force": 0.0, "peak_heave_acc": 1.0})
        rows.append({**base, "controller": "lqr", "max_stroke": stroke,
                     "max_actuator_force": force * fmax, "peak_heave_acc": 2.0 + dm,
                     "max_tyre_unload_ratio": 1.0 + 0.1 * i})
    rows.append({"key": "bad", "controller": "lqr", "scenario": "bump", "road_seed": 0,
                 "sample": 9, "status": "failed", "error": "SimulationError: runaway",
                 "d_sprung_mass": 0.0})
    out = analyse(rows, STUDY, ["sprung_mass"])["bump"]["lqr"]
    assert (out["n"], out["done"], out["failed"]) == (5, 4, 1)
    # the failed run counts as breaking every limit: 2 + 1 of 5
    assert out["limits"]["stroke"]["broken"] == 3 and out["limits"]["stroke"]["n"] == 5
    assert out["limits"]["force"]["broken"] == 2  # 1.01 A_p P_s and the failed run
    # tyre unloading vs 1.1 x passive (1.0) of the same car: 1.2 and 1.3 break it
    assert out["limits"]["tyre_load"]["broken"] == 3
    assert out["worst"]["max_stroke"]["sample"] == 3
    assert out["worst"]["max_stroke"]["deviations"] == {"sprung_mass": 0.2}
    assert out["sensitivity"]["max_stroke"]["sprung_mass"] == pytest.approx(1.0)
    assert out["sensitivity"]["peak_heave_acc"]["sprung_mass"] == pytest.approx(1.0)
    # Wilson interval: 0 of 4 gives (0, z^2 / (n + z^2)) = (0, 0.4899) for z = 1.96
    lo, hi = wilson_interval(0, 4)
    assert lo == 0.0 and hi == pytest.approx(1.96**2 / (4 + 1.96**2), rel=1e-12)


def test_sweep_config_tables(tmp_path) -> None:
    from ehas.errors import ParameterError
    from ehas.sweep.config import load_sweep_config

    path = tmp_path / "c.toml"
    path.write_text('[study]\nbump_duration = 0.5\n[sweep]\nsamples = 3\nmethod = "lhs"\n'
                    'road_seeds = [0, 1]\ncontrollers = ["skyhook"]\n'
                    '[sweep.ranges]\nsprung_mass = [-0.1, 0.1]\n'
                    '[pareto]\npoints = 2\n[pareto.ranges.skyhook]\ngain_factor = [0.5, 1]\n')
    study, mc, pareto = load_sweep_config(path)
    # montecarlo: one compile per design serves every car; pareto: a new law per point
    assert study.bump_duration == 0.5 and study.compile == "auto"
    assert load_sweep_config(path, command="pareto")[0].compile == "vm"
    path.write_text('[study]\ncompile = "vm"\n')
    assert load_sweep_config(path)[0].compile == "vm"  # the file's choice wins
    path.write_text('[study]\nbump_duration = 0.5\n[sweep]\nsamples = 3\nmethod = "lhs"\n'
                    'road_seeds = [0, 1]\ncontrollers = ["skyhook"]\n'
                    '[sweep.ranges]\nsprung_mass = [-0.1, 0.1]\n'
                    '[pareto]\npoints = 2\n[pareto.ranges.skyhook]\ngain_factor = [0.5, 1]\n')
    study, mc, pareto = load_sweep_config(path)
    assert mc.samples == 3 and mc.box.method == "lhs" and mc.road_seeds == (0, 1)
    assert mc.box.ranges == {"sprung_mass": (-0.1, 0.1)}
    assert pareto.points == 2 and pareto.knobs("skyhook") == {"gain_factor": [0.5, 1]}
    path.write_text("[sweep]\nsamples = 3\nbogus = 1\n")
    with pytest.raises(ParameterError, match="sweep.bogus"):
        load_sweep_config(path)
    path.write_text("[sweep.ranges]\nsprung_mass = [0.3, -0.3]\n")
    with pytest.raises(ParameterError, match="sweep.ranges.sprung_mass"):
        load_sweep_config(path)


@pytest.mark.parametrize("controller", ["passive", "skyhook"])
def test_sampled_car_starts_at_its_own_equilibrium(controller: str) -> None:
    # On a random road the wheels start at different heights, so the static equilibrium
    # depends on the springs and tyres.  Independent expectation for the ideal (passive)
    # car, which is linear: x0 = -A^-1 E q0 of the car as built.  For the EH car: the car
    # as built is at rest at x0 (f = 0), the nominal car is not.
    from ehas.models.plant import Plant
    from ehas.sweep.space import apply_deviations
    from ehas.sweep.task import simulate_task

    study = STUDY.replace(iso_duration=0.3)
    deviations = (("spring", 0.2), ("tyre_stiffness", -0.1), ("sprung_mass", 0.3))
    task = Task(controller, "iso-C", 4, 0, deviations, (), study)
    result = simulate_task(task).result
    x0, q0 = result.states[0], result.road[0]
    assert np.ptp(q0) > 1e-4                                   # an uneven start
    built = Plant(apply_deviations(study.params, dict(deviations)), result.plant[9:])
    nominal = Plant(study.params, built.kind)
    if built.kind == "ideal":
        lin, lin_nominal = built.linear(), nominal.linear()
        expected = -np.linalg.solve(lin.A, lin.E @ q0)
        # Newton's tolerance 1e-10 relative to max(|x|, 1) leaves ~1e-13 m here
        np.testing.assert_allclose(x0, expected, rtol=0, atol=1e-11)
        other = -np.linalg.solve(lin_nominal.A, lin_nominal.E @ q0)
        assert np.max(np.abs(other - expected)) > 1e-5          # the car matters here
    rest = np.array(built.dynamics()(x0, np.zeros(4), q0)).ravel()
    off = np.array(nominal.dynamics()(x0, np.zeros(4), q0)).ravel()
    np.testing.assert_allclose(rest, 0.0, atol=1e-8)           # Newton: 1e-10 relative
    assert np.max(np.abs(off)) > 1e-3


@pytest.mark.slow
def test_qp_mpc_tuning_is_a_design_on_its_nominal_plant() -> None:
    # the qp-mpc family's tuning builds a QP-MPC on the nominal EH plant with the default
    # force loop (it used to be built without its plant and failed with a TypeError); a
    # smaller acceptable force is a dearer force, so the tuned design differs from the
    # shipped one on the same car
    car = (("sprung_mass", 0.1),)
    tuned = run_task(Task("qp-mpc", "bump", 0, 0, car, (("force", 2000.0),), STUDY))
    shipped = run_task(Task("qp-mpc", "bump", 0, 0, car, (), STUDY))
    assert tuned["status"] == shipped["status"] == "done", (tuned["error"], shipped["error"])
    assert tuned["peak_heave_acc"] != shipped["peak_heave_acc"]
    assert tuned["max_actuator_force"] > 0.0


# -- chunks: several runs per Dask task, a bounded submission window ---------------------------

def _synthetic_run(task: Task) -> dict:
    """A record from the task alone, in microseconds; sample 1 of skyhook raises."""
    if task.controller == "skyhook" and task.sample == 1:
        raise RuntimeError(f"boom in sample {task.sample}")
    rec = task.describe()
    rec.update(status="done", error="", peak_heave_acc=1.0 + 0.25 * task.sample)
    return rec


def _always_killing_runner(task: Task) -> dict:
    """Kill the worker process every time it meets sample 1 of skyhook."""
    if task.controller == "skyhook" and task.sample == 1:
        os._exit(17)
    return _synthetic_run(task) if task.controller == "passive" else run_task(task)


class _CountingStore(RecordStore):
    """A store that remembers which keys each ``append`` wrote (in the client process)."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.appended: list[list[str]] = []

    def append(self, records) -> None:
        rows = list(records)
        self.appended.append([r["key"] for r in rows])
        super().append(rows)


@pytest.fixture
def by_value():
    """Ship this module's runners to the workers by value (they cannot import tests)."""
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        yield
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def test_chunked_records_equal_serial_records_bit_for_bit(tmp_path, cluster) -> None:
    tasks = small_tasks(2)  # real runs on the VM: 2 designs x 2 cars
    serial, dist = RecordStore(tmp_path / "s"), _CountingStore(tmp_path / "d")
    a = run_tasks(tasks, serial, workers=0, progress=False)
    b = run_tasks(tasks, dist, scheduler=cluster.scheduler_address, progress=False, chunk=3)
    assert a.as_dict() == b.as_dict() == {"done": 4, "failed": 0, "skipped": 0}
    assert b.chunk_sizes == [3, 1] and b.submitted == 2
    # one part per chunk, written as the chunk returned, holding that chunk's runs
    assert sorted(len(keys) for keys in dist.appended) == [1, 3]
    assert len(list(dist.path.glob("part-*.parquet"))) == 2
    for x, y in zip(serial.records(), dist.records(), strict=True):
        assert x == y  # every column, floats compared exactly


def test_a_failing_run_does_not_lose_its_chunk_mates(tmp_path, cluster, by_value) -> None:
    tasks = small_tasks(3)  # interleaved: (p0 s0 p1) (s1 p2 s2); s1 raises
    store = RecordStore(tmp_path / "f")
    stats = run_tasks(tasks, store, scheduler=cluster.scheduler_address, progress=False,
                      runner=_synthetic_run, chunk=3)
    assert stats.as_dict() == {"done": 5, "failed": 1, "skipped": 0}
    assert stats.chunk_sizes == [3, 3]
    by = {(r["controller"], r["sample"]): r for r in store.records()}
    assert by["skyhook", 1]["status"] == "failed"
    assert by["skyhook", 1]["error"] == "RuntimeError: boom in sample 1"
    assert by["skyhook", 1]["peak_heave_acc"] is None
    for mate in (("passive", 2), ("skyhook", 2)):
        assert by[mate]["status"] == "done" and by[mate]["peak_heave_acc"] == 1.5


def test_resume_with_chunks_skips_exactly_the_finished_keys(tmp_path, cluster,
                                                             by_value) -> None:
    tasks = small_tasks(4)
    store = _CountingStore(tmp_path / "r")
    first = run_tasks(tasks, store, scheduler=cluster.scheduler_address, progress=False,
                      runner=_synthetic_run, chunk=2, stop_after=3)
    finished = store.keys()
    assert first.done + first.failed == 3 and len(finished) == 3  # stopped mid-chunk
    store.appended.clear()
    second = run_tasks(tasks, store, scheduler=cluster.scheduler_address, progress=False,
                       runner=_synthetic_run, chunk=2)
    ran = [k for keys in store.appended for k in keys]
    assert sorted(ran) == sorted({t.key for t in tasks} - finished)
    assert second.skipped == 3 and second.done + second.failed == 5
    assert store.keys() == {t.key for t in tasks}


def test_submission_window_is_bounded(tmp_path, cluster, by_value, monkeypatch) -> None:
    """Counted at the client's submit and at each future's completion (not the engine's own
    bookkeeping): never more than 3 chunks per worker thread outstanding."""
    import threading

    import distributed

    from ehas.sweep.engine import CHUNKS_IN_FLIGHT_PER_THREAD

    lock, count = threading.Lock(), {"submitted": 0, "outstanding": 0, "max": 0}
    original = distributed.Client.submit

    def done(_future) -> None:
        with lock:
            count["outstanding"] -= 1

    def submit(self, *args, **kwargs):
        with lock:
            count["submitted"] += 1
            count["outstanding"] += 1
            count["max"] = max(count["max"], count["outstanding"])
        future = original(self, *args, **kwargs)
        future.add_done_callback(done)
        return future

    with distributed.Client(cluster) as client:  # a worker killed by a test may restart
        client.wait_for_workers(2, timeout=120)
    monkeypatch.setattr(distributed.Client, "submit", submit)
    box = ParameterBox(seed=3)
    rows = box.sample(40)
    tasks = [Task("passive", "bump", 0, i, tuple(zip(box.names, map(float, r), strict=True)),
                  (), STUDY) for i, r in enumerate(rows)]
    stats = run_tasks(tasks, RecordStore(tmp_path / "w"), scheduler=cluster.scheduler_address,
                      progress=False, runner=_synthetic_run, chunk=1)
    bound = CHUNKS_IN_FLIGHT_PER_THREAD * 2  # the cluster: 2 single-threaded workers
    assert stats.as_dict() == {"done": 40, "failed": 0, "skipped": 0}
    assert count["submitted"] == stats.submitted == 40
    assert 2 <= count["max"] <= bound and stats.max_in_flight <= bound


@pytest.mark.slow  # two worker restarts: ~10-20 s on a loaded 2-core machine
def test_a_chunk_that_keeps_killing_its_worker_is_split(tmp_path, cluster, by_value) -> None:
    """With no retry allowed, a chunk whose run kills the worker fails (KilledWorker); its
    runs then go one per Dask task: the culprit is recorded failed, its mates done."""
    from distributed import Client

    with Client(cluster) as client:
        old = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
        client.run_on_scheduler(
            lambda dask_scheduler: setattr(dask_scheduler, "allowed_failures", 0))
        try:
            tasks = small_tasks(2)  # interleaved: (p0 s0 p1 s1), s1 kills its worker
            store = RecordStore(tmp_path / "k")
            stats = run_tasks(tasks, store, scheduler=cluster.scheduler_address,
                              progress=False, runner=_always_killing_runner, chunk=4)
        finally:
            client.run_on_scheduler(
                lambda dask_scheduler: setattr(dask_scheduler, "allowed_failures", old))
    assert stats.as_dict() == {"done": 3, "failed": 1, "skipped": 0}
    assert stats.chunk_sizes == [4, 1, 1, 1, 1]
    by = {(r["controller"], r["sample"]): r for r in store.records()}
    assert by["skyhook", 1]["status"] == "failed"
    assert by["skyhook", 1]["error"].startswith("KilledWorker")
    assert by["skyhook", 0]["status"] == "done" and by["skyhook", 0]["peak_heave_acc"] > 0.5


def test_chunk_size_follows_the_runs_own_times() -> None:
    from ehas.errors import ParameterError
    from ehas.sweep.engine import MAX_CHUNK, chunk_size

    assert chunk_size([], 1000, 2) == 1                       # no result yet
    assert chunk_size([0.1, 0.1, 0.3, 0.05, 0.1], 1000, 2) == 5  # 0.5 s / median 0.1 s
    assert chunk_size([0.1, float("nan")], 1000, 2) == 5      # a lost run has no time
    assert chunk_size([0.1], 8, 2) == 2                       # the end: 8 runs, 4 chunks
    assert chunk_size([1e-5], 10**6, 2) == MAX_CHUNK
    assert chunk_size([2.0], 1000, 2) == 1
    with pytest.raises(ParameterError, match="chunk 0"):
        run_tasks(small_tasks(1), RecordStore(Path("unused")), workers=0, chunk=0)


def test_a_part_of_several_records_keeps_every_column(tmp_path) -> None:
    # a chunk's part may start with a failed run, which has no metrics: the part's columns
    # are the union of its records' (a schema from the first row alone dropped them)
    store = RecordStore(tmp_path / "p")
    store.append([{"key": "a", "status": "failed", "error": "E"},
                  {"key": "b", "status": "done", "error": "", "x": 1.5}])
    assert store.records() == [{"key": "a", "status": "failed", "error": "E", "x": None},
                               {"key": "b", "status": "done", "error": "", "x": 1.5}]
