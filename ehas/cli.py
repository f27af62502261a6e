"""The ``ehas`` command line (docs/conventions.md).

=====================  ====================================================  ===========
command                does                                                  exit
=====================  ====================================================  ===========
``ehas compare``       the main job: every controller on the bump test and   0
                       on an ISO road, tables, figures, ``results.json``
``ehas simulate``      one closed-loop run                                   0
``ehas check``         every design check, PASS/FAIL with its figure         0 / 1
``ehas codegen``       C export, compile, verification against Python        0 / 1
=====================  ====================================================  ===========

A usage or configuration error exits with 2 and one clear line on stderr.  With
``--json``, stdout carries only JSON.  Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from ehas.errors import CodegenError, DesignError, EhasError, ParameterError, SimulationError

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise _UsageError(f"{self.prog}: {message}")


class _UsageError(Exception):
    pass


def build_parser() -> argparse.ArgumentParser:
    from ehas.studies import CONTROLLER_NAMES, SCENARIO_NAMES

    parser = _Parser(prog="ehas", description="Workbench for electro-hydraulic active "
                     "suspension control: design, check, compare and export controllers.")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, required=True)
    names = ", ".join(CONTROLLER_NAMES)

    sim = sub.add_parser("simulate", help="one closed-loop run",
                         description="Run one controller on one scenario and print its "
                         "metrics.")
    sim.add_argument("--controller", required=True,
                     help=f"one of {names}; append @ideal for ideal actuators")
    sim.add_argument("--scenario", required=True, help=", ".join(SCENARIO_NAMES))
    sim.add_argument("--speed", type=float, help="speed [km/h] (default 20 bump, 72 ISO)")
    sim.add_argument("--duration", type=float, help="run length [s] (default 3 bump, 20 ISO)")
    sim.add_argument("--seed", type=int, default=0, help="road seed (default 0)")
    sim.add_argument("--config", help="TOML parameter/study file")
    sim.add_argument("--json", action="store_true", help="print JSON only")
    sim.add_argument("--plot", metavar="DIR", help="write PNG time histories to DIR")
    sim.add_argument("--save", metavar="FILE", help="save the run as .npz")

    cmp_ = sub.add_parser("compare", help="the main job: compare every controller",
                          description="Derive the controllers, run each on the bump test and "
                          "an ISO 8608 road, print Table-4-style tables and write report.md, "
                          "figures and results.json.")
    cmp_.add_argument("--config", help="TOML parameter/study file")
    cmp_.add_argument("--out", default="ehas-out/compare", help="output folder")
    cmp_.add_argument("--json", action="store_true", help="print JSON only")
    cmp_.add_argument("--controllers", help="comma-separated subset of controllers")
    cmp_.add_argument("--scenarios", help="comma-separated scenarios (default bump,iso-C)")
    cmp_.add_argument("--bump-duration", type=float, help="bump run length [s]")
    cmp_.add_argument("--iso-duration", type=float, help="ISO run length [s]")
    cmp_.add_argument("--no-plots", action="store_true", help="skip the PNG figures")

    chk = sub.add_parser("check", help="run every design check",
                         description="Run every design check; exit 1 if any fails.")
    chk.add_argument("--config", help="TOML design/parameter file")
    chk.add_argument("--json", action="store_true", help="print JSON only")
    chk.add_argument("--quick", action="store_true", help="shorter runs, fewer samples")

    cg = sub.add_parser("codegen", help="export a control law as C",
                        description="Export a controller's law as self-contained C99, "
                        "compile it and verify it against Python.")
    cg.add_argument("--controller", required=True, help=f"one of {names} (law controllers)")
    cg.add_argument("--out", required=True, help="output folder")
    cg.add_argument("--float", action="store_true", help="single-precision build")
    cg.add_argument("--no-compile", action="store_true", help="export only")
    cg.add_argument("--config", help="TOML parameter/study file")
    cg.add_argument("--json", action="store_true", help="print JSON only")
    return parser


def _split(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    return tuple(s.strip() for s in text.split(",") if s.strip())


def _cmd_simulate(args: argparse.Namespace) -> int:
    from ehas.report import format_metrics, run_meta
    from ehas.studies import (
        Progress,
        check_scenario,
        load_study_config,
        parse_controller,
        run_one,
    )

    config = load_study_config(args.config)
    config = config.replace(seed=args.seed)
    parse_controller(args.controller)
    check_scenario(args.scenario)
    if args.speed is not None and not args.speed > 0:
        raise ParameterError(f"--speed must be > 0 km/h, got {args.speed!r}")
    if args.duration is not None and not args.duration > 0:
        raise ParameterError(f"--duration must be > 0 s, got {args.duration!r}")
    progress = Progress(True)
    with progress.stage(f"simulate {args.controller} on {args.scenario}"):
        outcome = run_one(args.controller, args.scenario, config, speed_kmh=args.speed,
                          duration=args.duration)
    if args.plot:
        from ehas.report import plot_time_histories

        out = Path(args.plot)
        out.mkdir(parents=True, exist_ok=True)
        plot_time_histories({args.controller: outcome}, args.scenario, out,
                            reference="")
        _plot_strokes_forces(outcome, args.scenario, out)
    if args.save:
        outcome.result.save(args.save)
    if args.json:
        doc = {"controller": args.controller, "scenario": args.scenario,
               "metrics": {k: (None if v is None else float(v))
                           for k, v in outcome.metrics.items()},
               "meta": run_meta(params=config.params.name, seed=config.seed)}
        print(json.dumps(doc, indent=2))
    else:
        print(f"{args.controller} on {args.scenario} ({config.params.name} parameters)")
        print(format_metrics(outcome.metrics))
    return 0


def _plot_strokes_forces(outcome, scenario: str, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = outcome.result
    for key, label in (("strokes", "stroke [m]"), ("forces", "actuator force [N]")):
        fig, ax = plt.subplots(figsize=(8, 3.4))
        for i in range(4):
            ax.plot(r.time, r.signals[key][:, i], lw=0.9, label=f"corner {i + 1}")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=4)
        fig.tight_layout()
        fig.savefig(out / f"{scenario}_{key}.png", dpi=110)
        plt.close(fig)


def _cmd_compare(args: argparse.Namespace) -> int:
    from ehas.studies import Progress, compare_and_report, load_study_config

    config = load_study_config(args.config)
    changes = {}
    if args.controllers:
        changes["controllers"] = _split(args.controllers)
    if args.scenarios:
        changes["scenarios"] = _split(args.scenarios)
    if args.bump_duration:
        changes["bump_duration"] = args.bump_duration
    if args.iso_duration:
        changes["iso_duration"] = args.iso_duration
    if changes:
        config = config.replace(**changes)
    doc, text = compare_and_report(config, Path(args.out), Progress(True),
                                   plots=not args.no_plots)
    if args.json:
        print(json.dumps(doc, indent=2, allow_nan=False))
    else:
        print(text)
        print(f"\nwritten: {Path(args.out) / 'report.md'}, {Path(args.out) / 'results.json'}")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from ehas.checks import format_table, load_check_config, run_checks, to_json

    config = load_check_config(args.config)
    results = run_checks(config, quick=args.quick)
    what = {"config": config.source, "parameters": config.params.name}
    if args.json:
        print(json.dumps({**what, **to_json(results)}, indent=2, allow_nan=False))
    else:
        print(f"configuration: {what['config']}; parameters: {what['parameters']}")
        print(format_table(results))
    return 0 if all(r.passed for r in results) else 1


def _cmd_codegen(args: argparse.Namespace) -> int:
    from ehas.studies import export_controller, load_study_config

    config = load_study_config(args.config)
    summary = export_controller(args.controller, Path(args.out), config,
                                precision="float" if args.float else "double",
                                compile_and_verify=not args.no_compile)
    if args.json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        for key, value in summary.items():
            print(f"{key:28s} {value}")
    return 0


_COMMANDS = {"simulate": _cmd_simulate, "compare": _cmd_compare, "check": _cmd_check,
             "codegen": _cmd_codegen}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ehas`` console script; returns the exit code."""
    try:
        args = build_parser().parse_args(argv)
        return _COMMANDS[args.command](args)
    except _UsageError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except ParameterError as exc:
        print(f"ehas: error: {exc}", file=sys.stderr)
        return 2
    except (SimulationError, DesignError, CodegenError) as exc:
        print(f"ehas: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    except EhasError as exc:  # pragma: no cover - every EhasError is one of the above
        print(f"ehas: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
