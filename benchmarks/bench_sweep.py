"""Benchmark of the sweep engine (JSON on stdout).

- tasks/s with 1 and 2 LocalCluster workers on tasks of the same kind, after a warm-up task
  per worker, the two clusters run alternately five times and the median ratio is the
  figure (the scaling target is >= 1.8x); every repeat is in the JSON, with the workers'
  CPU seconds per run (and its 2-over-1 ratio: a run that costs more CPU with both cores
  busy caps the wall ratio below 2), and this process's CPU per run (the client, the
  scheduler and the nannies of a LocalCluster run here);
- the machine's ceiling for this workload, in each repeat beside the Dask pair: one plain
  process (no Dask) running a loop of the same runs alone, then two at once; the ratio of
  their rates is what any engine can reach here (``ceiling_no_dask_2_over_1``);
- scheduling overhead per task: (workers x wall - sum of the tasks' own times) / tasks,
  relative to the median task time (target <= 5 %); with the Dask tasks submitted, the
  median runs per Dask task (the engine's adaptive chunks) and the most Dask tasks in
  flight at once (its bounded window);
- a 256-sample Monte Carlo of 3 controllers (passive, skyhook, rmpc) on the bump through
  ``ehas montecarlo`` (cluster start included): its wall time;
- resume: the same sweep killed (SIGKILL of its process group) once 50 % of its records
  are in the store (counted from the parts' rows: a part holds one chunk's records),
  then rerun; rerun wall over the fresh run's wall (target <= 0.55), with a LocalCluster
  per invocation (``resume``) and on one running cluster every invocation joins
  (``resume_on_a_running_cluster``: what is left is the work itself, without the fixed
  start of a cluster, its workers' imports and designs);
- the fixed start of a fresh invocation: the wall time of a 1-sample ``ehas montecarlo``
  (3 runs) from its start to its exit, three times (``fresh_invocation_of_3_runs``), and
  its breakdown (``start``): the same fresh invocation, the same command again with
  nothing left to do, and the command's imports alone, each with the wall time and the
  CPU time of the command's own process, in this process's environment and with bytecode
  (``with_bytecode``: without ``PYTHONDONTWRITEBYTECODE``, the bytecode in a folder of the
  benchmark's own, as a user's installation has it);
- the resume ratio again at a larger size (``resume_at_<N>_samples``, 320 samples by
  default; the target is judged at the benchmark's own size, ``--samples``);
- peak resident memory of each worker (ru_maxrss), under a 1.5 GiB memory limit;
- the two closed-loop routes side by side on the same tasks: tasks/s on the CasADi VM and
  as compiled native code (plant parameters a runtime input), serially in this process
  from a fresh cache (compiles included) and again warm (``auto-warm``: new cars, the
  libraries already compiled and loaded), and the libraries each of 2 LocalCluster workers
  compiles into its own fresh cache folder (expected: two per controller design, the loop
  chunk and the law alone that times ``control_step_time``, whatever the number of cars).

The scaling and Monte Carlo sections run the sweeps' default route (compiled).

The machine is shared: the load average before and after is recorded.  Usage::

    python benchmarks/bench_sweep.py [--samples 256] [--bump-duration 1.5] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from ehas.studies import StudyConfig
from ehas.sweep.engine import DEFAULT_MEMORY_LIMIT, local_cluster, run_tasks
from ehas.sweep.space import ParameterBox
from ehas.sweep.store import RecordStore
from ehas.sweep.task import Task, run_task


def _tasks(study: StudyConfig, n: int, seed: int) -> list[Task]:
    box = ParameterBox(seed=seed)
    rows = box.sample(n)
    names = ("passive", "skyhook", "rmpc")
    return [Task(names[i % 3], "bump", 0, i, tuple(zip(box.names, map(float, r),
                                                        strict=True)), (), study)
            for i, r in enumerate(rows)]


def _peak_rss() -> int:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _cpu_seconds() -> float:
    import resource

    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _scaling_run(cluster, study: StudyConfig, n_tasks: int, seed: int, root: Path) -> dict:
    from distributed import Client

    with Client(cluster) as client:
        workers_before = client.run(_cpu_seconds)
        client_before = time.process_time()
        stats = run_tasks(_tasks(study, n_tasks, seed=seed),
                          RecordStore(root / f"scale{seed}"),
                          scheduler=cluster.scheduler_address, progress=False)
        client_cpu = time.process_time() - client_before
        workers_after = client.run(_cpu_seconds)
    worker_cpu = sum(workers_after[w] - workers_before[w] for w in workers_before)
    own = np.array(stats.task_seconds)
    workers = len(cluster.workers)
    run = {"tasks": n_tasks, "wall_seconds": stats.wall_seconds,
           # CPU of the worker processes (runs and the worker's Dask share) per run, and
           # of this process (client, scheduler and nannies: a LocalCluster's scheduler
           # runs here) per run: what competes with the runs for the two cores
           "worker_cpu_seconds_per_task": worker_cpu / n_tasks,
           "client_and_scheduler_cpu_seconds_per_task": client_cpu / n_tasks,
           "tasks_per_second": n_tasks / stats.wall_seconds,
           "task_seconds_median": float(np.median(own)),
           "task_seconds_p99": float(np.percentile(own, 99)),
           "task_seconds_max": float(own.max()),
           "overhead_per_task_seconds": (workers * stats.wall_seconds - own.sum()) / n_tasks,
           "dask_tasks": stats.submitted,
           "runs_per_dask_task_median": float(np.median(stats.chunk_sizes)),
           "dask_tasks_in_flight_max": stats.max_in_flight}
    run["overhead_fraction_of_task"] = (run["overhead_per_task_seconds"]
                                        / run["task_seconds_median"])
    return run


def plain_loop(n_tasks: int, seed: int, bump_duration: float) -> None:
    """One plain process (no Dask) running ``n_tasks`` runs in a loop: warm up (one run of
    each controller: designs, libraries), print ``ready``, wait for a line on stdin, run
    the loop and print its wall and CPU seconds as JSON (:func:`ceiling`)."""
    study = StudyConfig(bump_duration=bump_duration)
    for task in _tasks(study, 3, seed=seed + 500):
        run_task(task)
    tasks = _tasks(study, n_tasks, seed=seed)
    print("ready", flush=True)
    sys.stdin.readline()
    wall, cpu = time.perf_counter(), time.process_time()
    for task in tasks:
        run_task(task)
    print(json.dumps({"wall_seconds": time.perf_counter() - wall,
                      "cpu_seconds": time.process_time() - cpu}), flush=True)


def _plain_processes(count: int, n_tasks: int, seed: int, bump_duration: float) -> dict:
    """``count`` plain loops at once, released together after their warm-up."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--plain-loop", str(n_tasks),
           "--bump-duration", str(bump_duration)]
    procs = [subprocess.Popen([*cmd, "--plain-seed", str(seed + i)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
             for i in range(count)]
    try:
        for proc in procs:
            assert proc.stdout is not None
            while (line := proc.stdout.readline()) and line.strip() != "ready":
                pass
            assert line, "a plain loop stopped before its warm-up ended"
        for proc in procs:
            assert proc.stdin is not None
            proc.stdin.write("go\n")
            proc.stdin.flush()
        loops = [json.loads(proc.communicate(timeout=1800)[0].splitlines()[-1])
                 for proc in procs]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)
    return {"processes": count, "tasks_each": n_tasks,
            "tasks_per_second": sum(n_tasks / loop["wall_seconds"] for loop in loops),
            "wall_seconds_per_task": float(np.mean([loop["wall_seconds"] / n_tasks
                                                    for loop in loops])),
            "cpu_seconds_per_task": float(np.mean([loop["cpu_seconds"] / n_tasks
                                                   for loop in loops]))}


def ceiling(n_tasks: int, seed: int, bump_duration: float) -> dict:
    """The machine's own scaling of this workload, without Dask: one plain process alone,
    then two at once, each running the same loop of runs; the ratio of their rates."""
    one = _plain_processes(1, n_tasks, seed, bump_duration)
    two = _plain_processes(2, n_tasks, seed, bump_duration)
    return {"one": one, "two": two,
            "two_over_one": two["tasks_per_second"] / one["tasks_per_second"],
            "cpu_per_task_two_over_one": (two["cpu_seconds_per_task"]
                                          / one["cpu_seconds_per_task"])}


def scaling(study: StudyConfig, n_tasks: int, root: Path, repeats: int,
            ceiling_tasks: int) -> dict:
    """tasks/s on a 1-worker and a 2-worker cluster, alternately ``repeats`` times (both
    clusters up and warm all along, so a change of the machine's load falls on both), and
    in each repeat the no-Dask ceiling of :func:`ceiling` (``ceiling_tasks`` runs a
    process; 0 skips it)."""
    from distributed import Client

    # the clusters the sweeps start (forked workers, the engine's Dask settings)
    clusters = {w: local_cluster(w, DEFAULT_MEMORY_LIMIT) for w in (1, 2)}
    runs: dict[int, list[dict]] = {1: [], 2: []}
    ceilings: list[dict] = []
    try:
        for w, cluster in clusters.items():
            # warm-up: one task of each controller per worker (imports, designs)
            run_tasks(_tasks(study, 3 * w, seed=100 + w), RecordStore(root / f"warm{w}"),
                      scheduler=cluster.scheduler_address, progress=False)
        for rep in range(repeats):
            for w, cluster in clusters.items():
                runs[w].append(_scaling_run(cluster, study, n_tasks, 1000 * rep + w, root))
            if ceiling_tasks:
                ceilings.append(ceiling(ceiling_tasks, 1000 * rep + 7, study.bump_duration))
        rss = {}
        for w, cluster in clusters.items():
            with Client(cluster) as client:
                rss[w] = list(client.run(_peak_rss).values())
    finally:
        for cluster in clusters.values():
            cluster.close(timeout=30)
    ratios = [b["tasks_per_second"] / a["tasks_per_second"]
              for a, b in zip(runs[1], runs[2], strict=True)]
    per_workers = {}
    for w, rs in runs.items():
        per_workers[w] = {k: float(np.median([r[k] for r in rs])) for k in rs[0]}
        per_workers[w]["repeats"] = rs
        per_workers[w]["worker_peak_rss_bytes"] = rss[w]
    cpu_ratios = [b["worker_cpu_seconds_per_task"] / a["worker_cpu_seconds_per_task"]
                  for a, b in zip(runs[1], runs[2], strict=True)]
    out = {"per_workers": per_workers, "scaling_2_over_1_per_repeat": ratios,
           "scaling_2_over_1": float(np.median(ratios)),
           # above 1: a run costs more CPU with both cores busy (shared caches, memory
           # bandwidth, frequency); the wall ratio cannot beat 2 over this
           "worker_cpu_per_task_2_over_1_per_repeat": cpu_ratios,
           "worker_cpu_per_task_2_over_1": float(np.median(cpu_ratios)),
           "note": "per_workers figures are medians over the repeats"}
    if ceilings:
        out["ceiling_no_dask_per_repeat"] = ceilings
        out["ceiling_no_dask_2_over_1"] = float(np.median([c["two_over_one"]
                                                           for c in ceilings]))
        out["scaling_over_ceiling"] = out["scaling_2_over_1"] / out["ceiling_no_dask_2_over_1"]
    return out


def _children_cpu() -> float:
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _montecarlo(out: Path, samples: int, bump_duration: float, kill_at: int | None,
                scheduler: str | None = None, env: dict | None = None,
                cpu: list | None = None) -> tuple[float, dict | None]:
    """Wall time of one ``ehas montecarlo`` from its start to its exit (or to its kill);
    with ``cpu``, the CPU seconds of the command's own process are appended to it (the
    worker server and the workers are its children it does not wait for: not counted)."""
    where = ["--scheduler", scheduler] if scheduler else ["--workers", "2"]
    cmd = [sys.executable, "-m", "ehas.cli", "montecarlo", "--samples", str(samples),
           "--controllers", "skyhook", "rmpc", "--bump-duration", str(bump_duration),
           *where, "--out", str(out), "--json", "--no-plots"]
    start, cpu_before = time.perf_counter(), _children_cpu()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            start_new_session=True, text=True, env=env)
    if kill_at is None:
        stdout, _ = proc.communicate(timeout=7200)
        if cpu is not None:
            cpu.append(_children_cpu() - cpu_before)
        return time.perf_counter() - start, json.loads(stdout)
    # a part holds the records of one chunk: count rows from the parts' footers, each
    # part read once
    rows: dict[str, int] = {}
    folder = out / "records.parquet"
    while proc.poll() is None:
        for part in folder.glob("part-*.parquet") if folder.is_dir() else ():
            if part.name not in rows:
                rows[part.name] = pq.read_metadata(part).num_rows
        if sum(rows.values()) >= kill_at:
            os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its workers, at once
            break
        time.sleep(0.2)
    proc.wait(timeout=60)
    return time.perf_counter() - start, None


def _fresh_cache(root: Path, name: str) -> Path:
    path = root / name
    path.mkdir(mode=0o700)
    return path


def _set_cache(path: str) -> None:
    os.environ["EHAS_CACHE_DIR"] = path


def _libraries(path: Path) -> list[str]:
    return sorted(p.name.rsplit("_", 1)[0] for p in path.glob("*.so"))


def routes(study: StudyConfig, n_tasks: int, root: Path) -> dict:
    from distributed import Client, LocalCluster

    old_cache = os.environ["EHAS_CACHE_DIR"]
    out: dict = {"tasks": n_tasks, "designs": 3}
    try:
        for mode in ("vm", "auto", "auto-warm"):
            # auto-warm: the same kind of tasks again, with the libraries compiled and
            # loaded: what every later task of a design costs on a worker
            cache = (root / "cache-serial-auto" if mode == "auto-warm"
                     else _fresh_cache(root, f"cache-serial-{mode}"))
            _set_cache(str(cache))
            present = len(_libraries(cache))
            tasks = _tasks(study.replace(compile=mode.removesuffix("-warm")), n_tasks,
                           seed=12 if mode == "auto-warm" else 11)
            stats = run_tasks(tasks, RecordStore(root / f"route-{mode}"), workers=0,
                              progress=False)
            own = np.array(stats.task_seconds)
            out[mode] = {"wall_seconds": stats.wall_seconds,
                         "tasks_per_second": n_tasks / stats.wall_seconds,
                         "task_seconds_median": float(np.median(own)),
                         "task_seconds_p99": float(np.percentile(own, 99)),
                         "task_seconds_max": float(own.max()),
                         "libraries_compiled": len(_libraries(cache)) - present,
                         "done": stats.done, "failed": stats.failed}
        out["compiled_over_vm_tasks_per_second"] = (out["auto"]["tasks_per_second"]
                                                    / out["vm"]["tasks_per_second"])
        out["warm_compiled_over_vm_tasks_per_second"] = (
            out["auto-warm"]["tasks_per_second"] / out["vm"]["tasks_per_second"])
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address="127.0.0.1:0",
                               memory_limit=DEFAULT_MEMORY_LIMIT)
        try:
            with Client(cluster) as client:
                folders = {}
                for i, worker in enumerate(client.scheduler_info()["workers"]):
                    folders[worker] = str(_fresh_cache(root, f"cache-worker{i}"))
                    client.run(_set_cache, folders[worker], workers=[worker])
                tasks = _tasks(study.replace(compile="auto"), n_tasks, seed=13)
                stats = run_tasks(tasks, RecordStore(root / "route-cluster"),
                                  scheduler=cluster.scheduler_address, progress=False)
        finally:
            cluster.close(timeout=30)
        out["cluster_private_caches"] = {
            "workers": 2, "tasks": n_tasks, "done": stats.done,
            "libraries_per_worker": [_libraries(Path(f)) for f in folders.values()]}
    finally:
        _set_cache(old_cache)
    return out


def _resume_figures(samples: int, bump_duration: float, root: Path,
                    scheduler: str | None) -> tuple[float, dict, dict]:
    n_tasks = 3 * samples
    fresh_wall, fresh = _montecarlo(root / "fresh", samples, bump_duration, None, scheduler)
    killed_wall, _ = _montecarlo(root / "killed", samples, bump_duration, n_tasks // 2,
                                 scheduler)
    kept = len(RecordStore(root / "killed" / "records.parquet").keys())
    rerun_wall, rerun = _montecarlo(root / "killed", samples, bump_duration, None, scheduler)
    assert fresh is not None and rerun is not None
    complete = len(RecordStore(root / "killed" / "records.parquet").keys())
    figures = {"killed_after_seconds": killed_wall, "records_kept": kept,
               "kill_at_records": n_tasks // 2,
               "rerun_wall_seconds": rerun_wall, "rerun_tasks": rerun["tasks"],
               "records_after_rerun": complete,
               "rerun_over_fresh": rerun_wall / fresh_wall,
               # rates of the three phases: on a shared machine a change of load
               # between them moves the ratio above as much as the work does
               "tasks_per_second": {"fresh": n_tasks / fresh_wall,
                                    "until_kill": kept / killed_wall,
                                    "rerun": rerun["tasks"]["done"] / rerun_wall}}
    return fresh_wall, fresh, figures


def _imports(env: dict | None) -> dict:
    """Wall and CPU seconds of a fresh interpreter importing what the command's process
    imports before its first task (the CLI, the workbench, the Monte Carlo study)."""
    code = ("import time, resource; t = time.perf_counter(); import ehas.cli, "
            "ehas.sweep.montecarlo; u = resource.getrusage(resource.RUSAGE_SELF); "
            "print(time.perf_counter() - t, u.ru_utime + u.ru_stime)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600, check=True, env=env).stdout.split()
    return {"wall_seconds": float(out[0]), "cpu_seconds": float(out[1])}


def start_breakdown(bump_duration: float, root: Path, env: dict | None,
                    repeats: int = 3) -> dict:
    """The fixed start of an invocation, ``repeats`` times each: a fresh 1-sample sweep (3
    runs, ~0.5 s of work on 2 workers) from start to exit; the same command again with
    nothing left to do (every record in the store: no cluster, no worker server); and the
    command's imports alone.  Wall seconds and the CPU seconds of the command's own
    process (the server and the workers run beside it, on the other core)."""
    fresh_cpu: list[float] = []
    rerun_cpu: list[float] = []
    fresh = [_montecarlo(root / f"start{i}", 1, bump_duration, None, env=env,
                         cpu=fresh_cpu)[0] for i in range(repeats)]
    rerun = [_montecarlo(root / f"start{i}", 1, bump_duration, None, env=env,
                         cpu=rerun_cpu)[0] for i in range(repeats)]
    imports = [_imports(env) for _ in range(repeats)]
    return {"fresh_invocation_of_3_runs": {"wall_seconds": fresh, "cpu_seconds": fresh_cpu,
                                           "wall_seconds_median": float(np.median(fresh))},
            "rerun_with_nothing_to_do": {"wall_seconds": rerun, "cpu_seconds": rerun_cpu,
                                         "wall_seconds_median": float(np.median(rerun))},
            "command_imports": {"wall_seconds": [i["wall_seconds"] for i in imports],
                                "cpu_seconds": [i["cpu_seconds"] for i in imports],
                                "wall_seconds_median": float(np.median(
                                    [i["wall_seconds"] for i in imports]))}}


def _with_bytecode(root: Path) -> dict:
    """This process's environment without ``PYTHONDONTWRITEBYTECODE`` and with the
    compiled bytecode in a folder of the benchmark's own (``PYTHONPYCACHEPREFIX``): what a
    user's installation has (pip compiles an installed package; a source checkout writes
    ``__pycache__`` at its first import)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(root / "pycache")
    return env


def resume(samples: int, bump_duration: float, root: Path,
           large_samples: int = 0) -> dict:
    """The resume figures twice: each ``ehas montecarlo`` with its own LocalCluster (the
    laptop case: every invocation pays the cluster's start, the workers' imports and the
    designs), and on one running cluster that every invocation joins (``--scheduler``:
    the workers keep their designs and loaded libraries between invocations); the fixed
    start (:func:`start_breakdown`) in this environment and with bytecode; and, when
    ``large_samples``, the resume ratio of a larger sweep (own cluster per invocation)."""
    n_tasks = 3 * samples
    start = start_breakdown(bump_duration, root / "start", None)
    bytecode_env = _with_bytecode(root)
    # one invocation first writes the bytecode of everything the command, the server and
    # the workers import (with a prefix, Python reads bytecode from that tree only)
    _montecarlo(root / "bytecode-warm-up", 1, bump_duration, None, env=bytecode_env)
    start_bytecode = start_breakdown(bump_duration, root / "start-bytecode", bytecode_env)
    fresh_wall, fresh, own = _resume_figures(samples, bump_duration, root / "own", None)
    large = None
    if large_samples:
        large_fresh, _, large = _resume_figures(large_samples, bump_duration,
                                                root / "large", None)
        large.update(samples=large_samples, tasks=3 * large_samples,
                     fresh_wall_seconds=large_fresh)
    cluster = local_cluster(2, DEFAULT_MEMORY_LIMIT)
    try:
        address = cluster.scheduler_address
        _montecarlo(root / "warm-up", 2, bump_duration, None, address)  # designs, libraries
        _, _, joined = _resume_figures(samples, bump_duration, root / "joined", address)
    finally:
        cluster.close(timeout=30)
    return {"montecarlo": {"samples": samples, "controllers": 3, "tasks": n_tasks,
                           "bump_duration": bump_duration, "wall_seconds": fresh_wall,
                           "tasks_summary": fresh["tasks"],
                           "tasks_per_second": n_tasks / fresh_wall},
            "resume": own, "resume_on_a_running_cluster": joined,
            f"resume_at_{large_samples}_samples": large,
            "fresh_invocation_of_3_runs": start["fresh_invocation_of_3_runs"],
            "start": {"this_environment": start, "with_bytecode": start_bytecode,
                      "PYTHONDONTWRITEBYTECODE": os.environ.get("PYTHONDONTWRITEBYTECODE")}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--bump-duration", type=float, default=1.5)
    # 48 tasks per worker at 2 workers: with a dozen, the idle end of the last round
    # (about half a task per worker) alone costs ~4 % of the wall time
    ap.add_argument("--scaling-tasks", type=int, default=96)
    ap.add_argument("--scaling-repeats", type=int, default=5)
    ap.add_argument("--ceiling-tasks", type=int, default=48,
                    help="runs of each plain process of the no-Dask ceiling (0: skip it)")
    ap.add_argument("--plain-loop", type=int, metavar="N", help=argparse.SUPPRESS)
    ap.add_argument("--plain-seed", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--route-tasks", type=int, default=24)
    # 320 samples (960 runs): fresh, killed and rerun about 80 + 2 x 45 s at the quiet
    # run of record's 12 runs/s, within 3 extra minutes
    ap.add_argument("--resume-large-samples", type=int, default=320,
                    help="samples of the larger resume measurement (0: skip it)")
    ap.add_argument("--quick", action="store_true",
                    help="16 samples, 12 scaling tasks, 6 route tasks, 32 large samples")
    args = ap.parse_args()
    if args.plain_loop is not None:  # one process of the no-Dask ceiling
        plain_loop(args.plain_loop, args.plain_seed, args.bump_duration)
        return
    if args.quick:
        args.samples, args.scaling_tasks, args.scaling_repeats = 16, 12, 1
        args.route_tasks, args.ceiling_tasks = 6, 6
        args.resume_large_samples = min(args.resume_large_samples, 32)
    os.environ.setdefault("EHAS_CACHE_DIR", tempfile.mkdtemp(prefix="ehas-bench-cache-"))
    study = StudyConfig(bump_duration=args.bump_duration)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="ehas-bench-sweep-") as tmp:
        root = Path(tmp)
        doc = {"cores": os.cpu_count(), "load_average_before": load_before,
               "compile": study.compile, "memory_limit_per_worker": DEFAULT_MEMORY_LIMIT,
               "routes": routes(study, args.route_tasks, root),
               "scaling": scaling(study, args.scaling_tasks, root,
                                  args.scaling_repeats, args.ceiling_tasks)}
        doc.update(resume(args.samples, args.bump_duration, root,
                          args.resume_large_samples))
    doc["load_average_after"] = os.getloadavg()
    doc["targets"] = {"scaling_2_over_1 >= 1.8": doc["scaling"]["scaling_2_over_1"] >= 1.8,
                      "overhead <= 5 % of a task": all(
                          v["overhead_fraction_of_task"] <= 0.05
                          for v in doc["scaling"]["per_workers"].values()),
                      # judged at the benchmark's size (--samples, 256 by default)
                      "rerun <= 55 % of fresh": doc["resume"]["rerun_over_fresh"] <= 0.55,
                      "rerun <= 55 % of fresh, running cluster":
                          doc["resume_on_a_running_cluster"]["rerun_over_fresh"] <= 0.55}
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
