"""``ehas montecarlo`` and ``ehas pareto``: parsers and commands.

:func:`add_subcommands` adds both parsers to the ``ehas`` sub-parsers; :data:`COMMANDS`
maps their names to the functions that run them (exit code 0; a bad argument raises
:class:`~ehas.errors.ParameterError`, which the ``ehas`` entry point turns into exit 2 and
one line naming the argument).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Mapping
from typing import Any

from ehas.errors import ParameterError
from ehas.sweep.resume import completion_marker, invocation_fingerprint

__all__ = ["add_subcommands", "COMMANDS"]


def _positive_int(name: str, minimum: int = 1) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}"
                                             ) from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{name} must be >= {minimum}, got {value}")
        return value
    parse.__name__ = name
    return parse


def _common(p: argparse.ArgumentParser, out: str) -> None:
    p.add_argument("--config", help="TOML parameter/study/sweep file")
    p.add_argument("--out", default=out, help=f"output folder (default {out}); the record "
                   "store records.parquet in it makes a rerun resume")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="join a running Dask scheduler (tcp://host:port) instead of starting "
                   "a local cluster")
    p.add_argument("--workers", type=_positive_int("--workers", 0), metavar="W",
                   help="local cluster workers (default: the number of cores); 0 runs in "
                   "this process")
    p.add_argument("--json", action="store_true", help="print one JSON summary only")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--bump-duration", type=float, metavar="S", help="bump run length [s]")
    p.add_argument("--iso-duration", type=float, metavar="S", help="ISO run length [s]")


def add_subcommands(subparsers: Any) -> None:
    """Add the ``montecarlo`` and ``pareto`` parsers to ``ehas``'s sub-parsers."""
    mc = subparsers.add_parser(
        "montecarlo", help="robustness over the parameter box and road seeds",
        description="Run every controller over samples of the parameter box (Sobol or LHS) "
        "and road seeds on Dask; write the record store, report.md, summary.json and "
        "figures. A rerun skips finished tasks.")
    _common(mc, "ehas-out/montecarlo")
    mc.add_argument("--samples", type=_positive_int("--samples"), metavar="N",
                    help="parameter samples (default 64, or sweep.samples)")
    mc.add_argument("--controllers", nargs="+", metavar="NAME",
                    help="controllers, space-separated (passive is always added)")
    mc.add_argument("--scenarios", nargs="+", metavar="NAME", help="scenarios (default bump)")
    mc.add_argument("--road-seeds", nargs="+", type=_positive_int("--road-seeds", 0),
                    metavar="SEED", help="random-road seeds (default 0)")

    pa = subparsers.add_parser(
        "pareto", help="Pareto fronts of comfort, road holding and stroke over tuning",
        description="Sweep each controller family's tuning on Dask and compute the "
        "non-dominated front of comfort, road holding and stroke; write pareto.json, "
        "report.md and the figure.")
    _common(pa, "ehas-out/pareto")
    pa.add_argument("--controllers", nargs="+", required=True, metavar="NAME",
                    help="controller families, space-separated (e.g. skyhook lqr rmpc)")
    pa.add_argument("--points", type=_positive_int("--points"), metavar="N",
                    help="tuning points per family (default 32, or pareto.points)")
    pa.add_argument("--scenario", help="scenario (default bump, or pareto.scenario)")


def _names(values: list[str], arg: str, check: Callable[[str], Any]) -> tuple[str, ...]:
    for name in values:
        try:
            check(name)
        except ParameterError as exc:
            raise ParameterError(f"{arg}: {exc}") from None
    return tuple(values)


_DURATIONS = ("bump_duration", "iso_duration")


def _check_durations(args: argparse.Namespace) -> None:
    """Refuse a run length that is not > 0 (before the worker server starts)."""
    for arg in _DURATIONS:
        value = getattr(args, arg)
        if value is not None and not value > 0:
            raise ParameterError(f"--{arg.replace('_', '-')} must be > 0 s, got {value!r}")


def _study_changes(args: argparse.Namespace, study: Any) -> Any:
    _check_durations(args)
    changes = {arg: getattr(args, arg) for arg in _DURATIONS if getattr(args, arg) is not None}
    return study.replace(**changes) if changes else study


def _print(summary: Mapping[str, Any], args: argparse.Namespace, lines: list[str]) -> None:
    if args.json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        print("\n".join(lines))


_TASK_ARGUMENTS: Mapping[str, tuple[str, ...]] = {
    "montecarlo": ("samples", "controllers", "scenarios", "road_seeds", "bump_duration",
                   "iso_duration"),
    "pareto": ("controllers", "points", "scenario", "bump_duration", "iso_duration")}
# the arguments that define an invocation's tasks (with the configuration file and the
# code version): :func:`ehas.sweep.resume.invocation_fingerprint`


def _fingerprint(command: str, args: argparse.Namespace) -> str | None:
    arguments = {name: getattr(args, name) for name in _TASK_ARGUMENTS[command]}
    return invocation_fingerprint(command, arguments, args.config)


def _start_workers_early(args: argparse.Namespace, fingerprint: str | None) -> None:
    """Start the server the local workers fork from before the workbench is imported: it
    imports the task code on one core while this process imports it on the other
    (:mod:`ehas.sweep.forkserver`).  Not for a rerun of an invocation that finished (its
    completion marker present, :mod:`ehas.sweep.resume`): it has nothing to run, and
    should the store say otherwise, the engine starts the server then."""
    if args.scheduler is not None or args.workers == 0:
        return
    if fingerprint is not None and completion_marker(args.out, fingerprint).exists():
        return
    from ehas.sweep.forkserver import start_worker_server

    start_worker_server()


def _mark_complete(args: argparse.Namespace, fingerprint: str | None) -> None:
    """Write the completion marker: every task of this invocation is in the store."""
    if fingerprint is not None:
        marker = completion_marker(args.out, fingerprint)
        if marker.parent.is_dir():
            marker.touch()


def cmd_montecarlo(args: argparse.Namespace) -> int:
    """``ehas montecarlo``."""
    _check_durations(args)
    fingerprint = _fingerprint("montecarlo", args)
    _start_workers_early(args, fingerprint)
    from ehas.studies import check_scenario, parse_controller
    from ehas.sweep.config import load_sweep_config
    from ehas.sweep.montecarlo import run_montecarlo

    study, settings, _ = load_sweep_config(args.config, command="montecarlo")
    study = _study_changes(args, study)
    changes: dict[str, Any] = {}
    if args.samples is not None:
        changes["samples"] = args.samples
    if args.controllers:
        changes["controllers"] = _names(args.controllers, "--controllers", parse_controller)
    if args.scenarios:
        changes["scenarios"] = _names(args.scenarios, "--scenarios", check_scenario)
    if args.road_seeds:
        changes["road_seeds"] = tuple(args.road_seeds)
    settings = settings.replace(**changes) if changes else settings
    summary = run_montecarlo(study, settings, args.out, scheduler=args.scheduler,
                             workers=args.workers, progress=not args.json,
                             plots=not args.no_plots)
    _mark_complete(args, fingerprint)
    t = summary["tasks"]
    lines = [f"tasks: {t['done']} done, {t['failed']} failed, {t['skipped']} skipped",
             f"store: {summary['store']}", f"report: {args.out}/report.md"]
    for scenario, runs in summary["controllers"].items():
        for controller, e in runs.items():
            probs = ", ".join(f"{k} {v['probability']:.2f}" for k, v in e["limits"].items())
            lines.append(f"{scenario:8s} {controller:16s} P(break): {probs}")
    _print(summary, args, lines)
    return 0


def cmd_pareto(args: argparse.Namespace) -> int:
    """``ehas pareto``."""
    _check_durations(args)
    fingerprint = _fingerprint("pareto", args)
    _start_workers_early(args, fingerprint)
    from ehas.studies import check_scenario, parse_controller
    from ehas.sweep.config import load_sweep_config
    from ehas.sweep.pareto import run_pareto

    study, _, settings = load_sweep_config(args.config, command="pareto")
    study = _study_changes(args, study)
    controllers = _names(args.controllers, "--controllers", parse_controller)
    changes: dict[str, Any] = {}
    if args.points is not None:
        changes["points"] = args.points
    if args.scenario is not None:
        _names([args.scenario], "--scenario", check_scenario)
        changes["scenario"] = args.scenario
    settings = settings.replace(**changes) if changes else settings
    summary = run_pareto(study, settings, controllers, args.out, scheduler=args.scheduler,
                         workers=args.workers, progress=not args.json,
                         plots=not args.no_plots)
    _mark_complete(args, fingerprint)
    t = summary["tasks"]
    lines = [f"tasks: {t['done']} done, {t['failed']} failed, {t['skipped']} skipped",
             f"store: {summary['store']}", f"report: {args.out}/report.md"]
    for name, entry in summary["fronts"].items():
        if name != "passive" and entry is not None:
            lines.append(f"{name:16s} front {len(entry['front'])} of {entry['done']} points")
    _print(summary, args, lines)
    return 0


COMMANDS: Mapping[str, Callable[[argparse.Namespace], int]] = {
    "montecarlo": cmd_montecarlo, "pareto": cmd_pareto}
"""Dispatch entries of the two commands."""
