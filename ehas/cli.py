"""The ``ehas`` command line (docs/conventions.md).

=====================  ====================================================  ===========
command                does                                                  exit
=====================  ====================================================  ===========
``ehas compare``       the main job: every controller on the bump test and   0
                       on an ISO road, tables, figures, ``results.json``
``ehas simulate``      one closed-loop run                                   0
``ehas check``         every design check, PASS/FAIL with its figure         0 / 1
``ehas codegen``       C export, compile, verification against Python        0 / 1
``ehas montecarlo``    robustness over the parameter box (Dask, resumable)   0
``ehas pareto``        Pareto fronts of each family over its tuning          0
=====================  ====================================================  ===========

A usage or configuration error exits with 2 and one clear line on stderr.  With
``--json``, stdout carries only JSON.  Progress goes to stderr.

A controller or scenario is a registered name (``ehas.registry``) or a
``package.module:callable`` reference to the user's own builder; ``@ideal`` after a
controller asks for ideal force actuators.

Each command imports the workbench (``ehas.studies``, ``ehas.checks``) when it runs, not
at module import: with those imports at the top, ``ehas --help`` took 4.8-5.8 s (CasADi,
cvxpy, the design modules) instead of 0.28 s (measured on the 2-core machine under load
5-7).  These are imports within the workbench layer; no layer below is imported here.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ehas.errors import CodegenError, DesignError, EhasError, ParameterError, SimulationError
from ehas.solvers.atomic import check_output_dir
from ehas.sweep import cli as sweep_cli
from ehas.workers import RunsInterrupted

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise _UsageError(f"{self.prog}: {message}")


class _UsageError(Exception):
    pass


_CONTROLLERS_HELP = ("passive, skyhook, lqr, rmpc, rmpc-nominal, qp-mpc, qp-mpc-preview, or "
                     "package.module:callable; append @ideal for ideal actuators")
_SCENARIOS_HELP = "bump, iso-A ... iso-H, or package.module:callable"
_FAULT_HELP = ("a fault KIND[:TARGET]@START[..END][=VALUE], repeatable: stuck-spool:fl@0.4, "
               "lost-actuator:rr@0.5=closed|bypass, supply-drop@0.5=0.6, "
               "sensor-bias:z@0=0.005, sensor-noise:velocities@0=0.01, "
               "sensor-delay:all@0=0.005, qp-fail@0.5=0.1 (SI units; docs/howto/faults.md)")


def _add_fault_options(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--fault", action="append", metavar="SPEC", help=f"{_FAULT_HELP}; {what}")
    parser.add_argument("--fault-seed", type=int, metavar="N",
                        help="seed of the sensor noise (default: [faults] seed, else 0)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = _Parser(prog="ehas", description="Workbench for electro-hydraulic active "
                     "suspension control: design, check, compare and export controllers.")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, required=True)

    sim = sub.add_parser("simulate", help="one closed-loop run",
                         description="Run one controller on one scenario and print its "
                         "metrics.")
    sim.add_argument("--controller", required=True, help=_CONTROLLERS_HELP)
    sim.add_argument("--scenario", required=True, help=_SCENARIOS_HELP)
    sim.add_argument("--speed", type=float, help="speed [km/h] (default 20 bump, 72 ISO)")
    sim.add_argument("--duration", type=float, help="run length [s] (default 3 bump, 20 ISO)")
    sim.add_argument("--seed", type=int, help="road seed (default: the config's, else 0)")
    sim.add_argument("--config", help="TOML parameter/study file")
    sim.add_argument("--json", action="store_true", help="print JSON only")
    sim.add_argument("--progress", action="store_true",
                       help="progress on stderr even under --json or when "
                       "stderr is not a terminal")
    sim.add_argument("--plot", metavar="DIR",
                     help="write PNG figures to DIR, named CONTROLLER_SCENARIO_*.png, with "
                     "the passive car for reference")
    sim.add_argument("--save", metavar="FILE|DIR", help="save the run as .npz (into DIR as "
                     "CONTROLLER_SCENARIO.npz when DIR is a folder or ends with /)")
    _add_fault_options(sim, "the faults act together in the run, which is compared with "
                       "the fault-free run")

    cmp_ = sub.add_parser("compare", help="the main job: compare every controller",
                          description="Derive the controllers, run each on the bump test and "
                          "an ISO 8608 road, print Table-4-style tables and write report.md, "
                          "figures and results.json.")
    cmp_.add_argument("--config", help="TOML parameter/study file")
    cmp_.add_argument("--out", default="ehas-out/compare", help="output folder")
    cmp_.add_argument("--json", action="store_true", help="print JSON only")
    cmp_.add_argument("--progress", action="store_true",
                       help="progress on stderr even under --json or when "
                       "stderr is not a terminal")
    cmp_.add_argument("--controllers", help="comma-separated subset of controllers")
    cmp_.add_argument("--scenarios", help="comma-separated scenarios (default bump,iso-C)")
    cmp_.add_argument("--bump-duration", type=float, help="bump run length [s]")
    cmp_.add_argument("--iso-duration", type=float, help="ISO run length [s]")
    cmp_.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    _add_fault_options(cmp_, "each fault is a scenario of its own: every controller runs "
                       "under it alone, against its fault-free run")

    chk = sub.add_parser("check", help="run every design check",
                         description="Run every design check; exit 1 if any fails.")
    chk.add_argument("--config", help="TOML design/parameter file")
    chk.add_argument("--json", action="store_true", help="print JSON only")
    chk.add_argument("--progress", action="store_true",
                       help="progress on stderr even under --json or when "
                       "stderr is not a terminal")
    chk.add_argument("--quick", action="store_true", help="shorter runs, fewer samples")
    chk.add_argument("--controller", help="check this controller instead of the RMPC design: "
                     + _CONTROLLERS_HELP)

    cg = sub.add_parser("codegen", help="export a control law as C",
                        description="Export a controller's law as self-contained C99, "
                        "compile it and verify it against Python. A QP-MPC exports its "
                        "shipped QP route (DAQP and the controller's QP data).")
    cg.add_argument("--controller", required=True,
                    help=_CONTROLLERS_HELP + " (controllers with a CasADi law, and the "
                    "QP-MPCs)")
    cg.add_argument("--out", required=True,
                    help="output folder: new, empty, or made by an earlier export")
    cg.add_argument("--force", action="store_true",
                    help="write into an existing non-empty folder ehas did not create")
    cg.add_argument("--float", action="store_true", help="single-precision build")
    cg.add_argument("--no-compile", action="store_true", help="export only")
    cg.add_argument("--config", help="TOML parameter/study file")
    cg.add_argument("--json", action="store_true", help="print JSON only")
    cg.add_argument("--progress", action="store_true",
                       help="progress on stderr even under --json or when "
                       "stderr is not a terminal")

    sweep_cli.add_subcommands(sub)
    return parser


def _split(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    return tuple(s.strip() for s in text.split(",") if s.strip())


def _with_faults(config: Any, args: argparse.Namespace) -> Any:
    """The study with ``--fault`` (replacing ``[faults] run``) and ``--fault-seed``."""
    from ehas.config import check_seed
    from ehas.faults import parse_fault

    changes: dict[str, Any] = {}
    if args.fault:
        changes["faults"] = tuple(parse_fault(text, field="--fault") for text in args.fault)
    if args.fault_seed is not None:
        changes["fault_seed"] = check_seed(args.fault_seed, "--fault-seed")
    return config.replace(**changes) if changes else config


def _progress(args: argparse.Namespace) -> Any:
    from ehas.progress import progress_for_cli

    return progress_for_cli(json_output=args.json, asked=args.progress)


def _warn_limits(runs: dict[str, dict[str, Any]]) -> None:
    """One warning line on stderr per run that breaks a limit (``{scenario: {name: m}}``)."""
    for scenario, by_name in runs.items():
        for name, m in by_name.items():
            broken = m.get("broken_limits") or []
            if broken:
                print(f"ehas: warning: {name} on {scenario} breaks {', '.join(broken)}"
                      + (f" (clip_count {int(m['clip_count'])})"
                         if "pressure_clip" in broken else ""), file=sys.stderr)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from ehas import studies
    from ehas.config import check_duration, check_seed, check_speed, load_config
    from ehas.limits import check_limits, describe_broken
    from ehas.registry import check_scenario, parse_controller
    from ehas.report import clean_json, format_metrics, run_meta

    config = _with_faults(load_config(args.config).study, args)
    if args.seed is not None:
        config = config.replace(seed=check_seed(args.seed, "--seed"))
    parse_controller(args.controller, field="--controller")
    check_scenario(args.scenario, field="--scenario")
    if args.speed is not None:
        check_speed(args.speed, "--speed")
    if args.duration is not None:
        check_duration(args.duration, "--duration")
    plot_dir = check_output_dir(args.plot, option="--plot") if args.plot else None
    save_path = _save_target(args.save, args.controller, args.scenario) if args.save else None
    progress = _progress(args)
    # the passive car on the same road: the bump's road-holding limit and the plots' reference
    need_passive = args.controller != "passive" and (bool(args.plot) or
                                                      not args.scenario.startswith("iso-"))
    faults = config.faults
    progress.plan((2 if need_passive else 1) + bool(faults), "simulate")
    run_args: dict[str, Any] = {
        "speed_kmh": args.speed, "duration": args.duration,
        "speed_field": "--speed" if args.speed is not None else None,
        "duration_field": "--duration" if args.duration is not None else None}
    fault_free = None
    if faults:
        with progress.stage(f"simulate {args.controller} on {args.scenario} (fault-free)"):
            fault_free = studies.run_one(args.controller, args.scenario, config, **run_args)
    with progress.stage(f"simulate {args.controller} on {args.scenario}"
                        + (f" under {', '.join(f.text for f in faults)}" if faults else "")):
        outcome = studies.run_one(args.controller, args.scenario, config, faults=faults,
                                  fault_field="--fault" if args.fault else "faults.run",
                                  **run_args)
    if save_path is not None:  # the run first, then the figures
        outcome.result.save(save_path, option="--save")
    passive = outcome
    if need_passive:
        with progress.stage(f"simulate passive on {args.scenario} (reference)"):
            passive = studies.run_one("passive", args.scenario, config, speed_kmh=args.speed,
                                      duration=args.duration)
    progress.close()
    verdict = check_limits(outcome.metrics, config.params, args.scenario, passive.metrics)
    metrics = dict(outcome.metrics, limits_ok=verdict.limits_ok,
                   broken_limits=list(verdict.broken_limits))
    if not verdict.limits_ok:
        print(describe_broken(args.controller, args.scenario, verdict), file=sys.stderr)
    if args.plot:
        from ehas.report import plot_psd, plot_time_histories

        out = plot_dir
        stem = _file_stem(args.controller, args.scenario)
        runs = {"passive": passive, args.controller: outcome}
        active = [] if args.controller == "passive" else [args.controller]
        if args.scenario.startswith("iso-"):
            plot_psd(runs, args.scenario, out, controllers=active,
                     filename=f"{stem}_psd.png")
        else:
            plot_time_histories(runs, args.scenario, out, controllers=active,
                                filename=f"{stem}_body_acc.png",
                                title=f"{args.controller} on {args.scenario}: body "
                                      "accelerations")
        _plot_strokes_forces(outcome, stem, out)
    degradation = None
    if fault_free is not None:
        degradation = studies.fault_degradation(outcome.metrics, fault_free.metrics)
    if args.json:
        doc = {"controller": args.controller, "scenario": args.scenario,
               "metrics": {k: (v if isinstance(v, bool | list) or v is None else float(v))
                           for k, v in metrics.items()},
               "meta": run_meta(params=config.params.name, seed=config.seed,
                                run=studies.run_record(outcome))}
        if fault_free is not None:
            doc["faults"] = [{"fault": f.text, "description": f.describe()} for f in faults]
            doc["fault_free"] = clean_json(fault_free.metrics)
            doc["degradation_pct"] = clean_json(degradation)
            doc["meta"]["fault_seed"] = config.fault_seed
        print(json.dumps(doc, indent=2, allow_nan=False))
    else:
        print(f"{args.controller} on {args.scenario} ({config.params.name} parameters)"
              + ("".join(f"\nunder {f.text}: {f.describe()}" for f in faults)))
        print(format_metrics(metrics))
        state = "ok" if verdict.limits_ok else "BROKEN: " + ", ".join(verdict.broken_limits)
        print(f"{'limits':28s} {state}")
        if degradation is not None:
            print("change against the fault-free run:")
            for key, pct in degradation.items():
                if pct is not None:
                    print(f"  {key:26s} {pct:+.1f} %")
    return 0


def _save_target(save: str, controller: str, scenario: str) -> Path:
    """The ``.npz`` file of ``--save``: inside the folder when it names a folder (an
    existing one, or a path ending in ``/``), else the file itself (``.npz`` appended when
    missing).  Its folder is checked writable before the run."""

    if save == "":
        raise ParameterError("--save = '': allowed: a file or folder path")
    path = Path(save)
    if path.is_dir() or save.endswith(("/", "\\")):
        folder = check_output_dir(path, option="--save")
        stem = "".join(ch if ch.isalnum() or ch in "-_" else "_"
                       for ch in f"{controller}_{scenario}")
        return folder / f"{stem}.npz"
    check_output_dir(path.parent if str(path.parent) else ".", option="--save")
    target = path if path.suffix == ".npz" else path.with_name(path.name + ".npz")
    if target.exists() and not target.is_file():
        raise ParameterError(f"--save = '{save}': '{target}' exists and is not a file")
    return target


def _file_stem(controller: str, scenario: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "-"
                   for ch in f"{controller.replace('@', '-')}_{scenario}")


def _plot_strokes_forces(outcome: Any, stem: str, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ehas.report import save_figure

    r = outcome.result
    for key, label in (("strokes", "stroke [m]"), ("forces", "actuator force [N]")):
        fig, ax = plt.subplots(figsize=(8, 3.4))
        for i, colour in enumerate(("#0072B2", "#E69F00", "#009E73", "#D55E00")):
            ax.plot(r.time, r.signals[key][:, i], lw=0.9, color=colour,
                    label=f"corner {i + 1}")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        fig.legend(fontsize=7, loc="outside right center", frameon=False)
        fig.set_layout_engine("constrained")
        save_figure(fig, out / f"{stem}_{key}.png", option="--plot")


def _cmd_compare(args: argparse.Namespace) -> int:
    from ehas import studies
    from ehas.config import load_config

    out_dir = check_output_dir(args.out, option="--out")  # before any work ('' is refused)
    config = _with_faults(load_config(args.config).study, args)
    changes: dict[str, object] = {}
    if args.controllers:
        changes["controllers"] = _split(args.controllers)
    if args.scenarios:
        changes["scenarios"] = _split(args.scenarios)
    if args.bump_duration is not None:
        changes["bump_duration"] = args.bump_duration
    if args.iso_duration is not None:
        changes["iso_duration"] = args.iso_duration
    if changes:
        config = config.replace(**changes)
    doc, text = studies.compare_and_report(config, out_dir, _progress(args),
                                           plots=not args.no_plots, option="--out")
    _warn_limits({s: v["controllers"] for s, v in doc["scenarios"].items()})
    if args.json:
        print(json.dumps(doc, indent=2, allow_nan=False))
    else:
        print(text)
        out = Path(args.out)
        print(f"\nwritten: {out / 'report.md'}, {out / 'report.html'}, {out / 'results.json'}")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from ehas import checks
    from ehas.config import load_config
    from ehas.registry import parse_controller

    config = load_config(args.config)
    if args.controller is not None:
        parse_controller(args.controller, field="--controller")
    results = checks.run_checks(config, quick=args.quick, controller=args.controller,
                                progress=_progress(args))
    what = {"config": config.source, "parameters": config.params.name}
    if args.json:
        print(json.dumps({**what, **checks.to_json(results)}, indent=2, allow_nan=False))
    else:
        print(f"configuration: {what['config']}; parameters: {what['parameters']}")
        print(checks.format_table(results))
    return 0 if all(r.passed for r in results) else 1


def _cmd_codegen(args: argparse.Namespace) -> int:
    from ehas import studies
    from ehas.config import load_config
    from ehas.registry import parse_controller

    out = studies.prepare_export_dir(args.out, force=args.force, option="--out")  # first
    config = load_config(args.config).study
    parse_controller(args.controller, field="--controller")
    with _progress(args).stage(f"codegen {args.controller} (export, compile, verify)"):
        summary = studies.export_controller(args.controller, out, config,
                                            precision="float" if args.float else "double",
                                            compile_and_verify=not args.no_compile,
                                            force=args.force)
    if args.json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        for key, value in summary.items():
            print(f"{key:28s} {value}")
    return 0


_COMMANDS = {"simulate": _cmd_simulate, "compare": _cmd_compare, "check": _cmd_check,
             "codegen": _cmd_codegen, **sweep_cli.COMMANDS}


def _terminate(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ehas`` console script; returns the exit code.

    SIGTERM is handled as SIGINT: the command stops, writes what has finished (``compare``)
    and exits with 130 and one line.
    """
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return _main(argv)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main(argv: Sequence[str] | None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return _COMMANDS[args.command](args)
    except KeyboardInterrupt as exc:
        name = str(exc) or "SIGINT"
        print(f"ehas: interrupted by {name}", file=sys.stderr)
        return 130
    except _UsageError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except ParameterError as exc:
        print(f"ehas: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except RunsInterrupted as exc:
        print(f"ehas: {exc}; the finished runs are in results.json", file=sys.stderr)
        return 130
    except (SimulationError, DesignError, CodegenError) as exc:
        print(f"ehas: {type(exc).__name__}: {_one_line(exc)}", file=sys.stderr)
        return 1
    except EhasError as exc:  # pragma: no cover - every EhasError is one of the above
        print(f"ehas: {exc}", file=sys.stderr)
        return 1


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
