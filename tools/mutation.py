"""Mutation testing of ehas, one module at a time, with mutmut (>= 3).

mutmut copies the code it mutates into ``mutants/`` and imports it from there, so it needs
the import layout (``ehas/design/lyapunov.py``), while this repository maps the folders
``models/``, ``design/`` and ``solvers/`` onto ``ehas.*`` by ``package-dir``.  For every
module this script therefore assembles a throw-away tree under ``--work`` (default
``/tmp/ehas-mutation``)::

    <work>/<module>/ehas/...            ehas/, with models/, design/, solvers/ inside
    <work>/<module>/tests/...           the test files that cover the module (and tests/data)
    <work>/<module>/pyproject.toml      [tool.mutmut] for that module alone

runs ``mutmut run`` there (with ``functions`` given: only the mutants of those
functions; a method is named ``Class.method``) and writes a JSON summary per module:
killed, survived, timeout, no tests, and the names of the survivors (``mutmut show <name>``
in that folder prints the diff).  ``--retry`` runs only the survivors of the previous run
again, in a tree assembled afresh with the current tests (before/after of added tests).

Usage::

    python tools/mutation.py [--work DIR] [--max-children N] [--retry] MODULE [MODULE ...]
    python tools/mutation.py --list

``make mutation`` runs the modules of :data:`DEFAULT_RUN`.  It is slow (minutes per module
on two cores) and is not part of ``make test``; the scores are recorded in
docs/testing/mutation.md.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PACKAGE_DIRS = {"ehas": "ehas", "ehas/models": "models", "ehas/design": "design",
                "ehas/solvers": "solvers"}
"""Import path -> folder in this repository (pyproject ``package-dir``)."""


@dataclass(frozen=True)
class Target:
    """One mutation run: the file mutated, the tests run against it and, optionally, the
    functions whose mutants are tried (``name`` or ``Class.method``: mutmut's
    ``x_<name>__mutmut_*`` and ``xǁ<Class>ǁ<method>__mutmut_*``) and test ids left out
    (``deselect``: pytest node ids, e.g. a C-export test that compiles for seconds and checks
    nothing the other tests of the file miss)."""

    source: str
    tests: tuple[str, ...]
    functions: tuple[str, ...] = ()
    deselect: tuple[str, ...] = ()


def mangled_name(function: str) -> str:
    """mutmut's name of a function (``x_f``) or method (``xǁClassǁmethod``)."""
    cls, dot, name = function.rpartition(".")
    return f"xǁ{cls}ǁ{name}" if dot else f"x_{name}"


MODULES: dict[str, Target] = {
    "metrics": Target("ehas/metrics.py", ("tests/ehas/test_metrics.py",
                                          "tests/ehas/test_metrics_contract.py")),
    "lyapunov-checks": Target(
        "ehas/design/lyapunov.py",
        ("tests/design/test_lyapunov.py", "tests/design/test_check_anchors.py"),
        ("trajectory_check", "lyapunov_values", "lyapunov_check", "robust_lmi_margin",
         "robust_lmi_check")),
    "rmpc-gains": Target(
        "ehas/design/rmpc.py", ("tests/design/test_rmpc.py",),
        ("_pi_exact", "_pi", "cost_matrix", "_solve_fraction", "chen_gains_exact",
         "chen_gains", "companion_matrix", "error_dynamics_roots")),
    "checks-constraints": Target(
        "ehas/checks.py", ("tests/ehas/test_checks.py", "tests/ehas/test_check_rows_fail.py"),
        ("constraint_results", "to_json", "_json_figure", "format_table", "_figure_text")),
    # Models, fractional and fuzzy modules (docs/testing/mutation.md).
    "vehicle": Target("ehas/models/vehicle.py", ("tests/models/test_vehicle.py",
                                                  "tests/models/test_vehicle_contract.py")),
    "hydraulics": Target("ehas/models/hydraulics.py",
                         ("tests/models/test_hydraulics.py",
                          "tests/models/test_hydraulics_contract.py")),
    "road": Target(
        "ehas/models/road.py",
        ("tests/models/test_road.py", "tests/models/test_road_contract.py"),
        ("_time_grid", "iso8608_class_bounds", "iso8608_psd", "road_psd", "ou_coefficients",
         "_ou_track", "RoadProfile.at", "RoadProfile.rate", "Iso8608Road.generate",
         "_triangle", "BumpTest.generate", "load_road_csv")),
    "fopid": Target(
        "ehas/design/fopid.py",
        ("tests/design/test_fopid.py", "tests/design/test_fopid_contract.py"),
        ("gl_weights", "_scale_by_step", "gl_derivative", "GLDifferintegrator.step",
         "_standard_fractional", "_with_integer_part", "_tidy", "oustaloup",
         "_quadratic_roots", "oustaloup_refined", "zpk_freqresp", "sos_freqresp",
         "discretize_zpk", "FOPID.__init__", "FOPID._operator", "FOPID._kernel",
         "FOPID.continuous_freqresp", "FOPID.approx_freqresp", "FOPID.discrete_freqresp"),
        ("tests/design/test_fopid.py::test_casadi_step_exports_to_c",)),
    "fuzzy": Target(
        "ehas/design/fuzzy.py",
        ("tests/design/test_fuzzy.py",),
        ("fls_basis", "FuzzySettings.centres", "FuzzySettings.widths",
         "FuzzyApproximator.rule_centres", "FuzzyApproximator.basis_values",
         "FuzzyApproximator.evaluate", "FuzzyApproximator.fit_least_squares",
         "radial_projection", "weight_rate", "weight_update", "robust_term", "alpha_rate",
         "alpha_update", "lyapunov_matrix", "build_robust_law"),
        ("tests/design/test_fuzzy.py::test_step_exports_to_c_and_matches",)),
}
"""The modules this script knows, by name."""

DEFAULT_RUN = ("metrics", "rmpc-gains", "lyapunov-checks", "checks-constraints")
"""What ``make mutation`` runs."""


def _assemble(target: Target, where: Path) -> None:
    if where.exists():
        shutil.rmtree(where)
    for dest, src in PACKAGE_DIRS.items():
        shutil.copytree(ROOT / src, where / dest, dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    tests = where / "tests"
    shutil.copytree(ROOT / "tests" / "data", tests / "data")
    for sub in {Path(t).parent for t in target.tests}:
        (where / sub).mkdir(parents=True, exist_ok=True)
    for helper in ROOT.glob("tests/**/*.py"):  # conftest files and shared helpers
        if helper.name == "conftest.py" or not helper.name.startswith("test_"):
            dest = where / helper.relative_to(ROOT)
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(helper, dest)
    for t in target.tests:
        shutil.copy2(ROOT / t, where / t)
    tests_list = ", ".join(json.dumps(t) for t in target.tests)
    pytest_args = ["-q", "-p", "no:cacheprovider", "-m", "not slow"]
    for node in target.deselect:
        pytest_args += ["--deselect", node]
    (where / "pyproject.toml").write_text(
        "[tool.mutmut]\n"
        'source_paths = ["ehas"]\n'
        f"only_mutate = [{json.dumps(target.source)}]\n"
        f"pytest_add_cli_args_test_selection = [{tests_list}]\n"
        f"pytest_add_cli_args = [{', '.join(json.dumps(a) for a in pytest_args)}]\n"
        "timeout_multiplier = 5.0\n"
        "use_git_change_detection = false\n\n"
        "[tool.pytest.ini_options]\n"
        'markers = ["slow: long-running cases"]\n')


def _results(where: Path) -> dict[str, str]:
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"],
                         cwd=where, capture_output=True, text=True, check=False)
    status: dict[str, str] = {}
    for line in out.stdout.splitlines():
        if ":" in line:
            name, _, st = line.strip().rpartition(":")
            status[name.strip()] = st.strip()
    return status


def run_module(name: str, work: Path, max_children: int, retry: bool = False) -> dict:
    """Assemble, run mutmut and summarise one module (see the module docstring).

    With ``retry`` only the survivors (and the mutants no test reached) of the previous run
    (``<work>/<name>.json``) are run again, in a tree assembled afresh with the current
    tests; the summary goes to ``<work>/<name>-retry.json``.
    """
    target = MODULES[name]
    where = work / name
    module = target.source[:-3].replace("/", ".")
    if retry:
        previous = json.loads((work / f"{name}.json").read_text())
        patterns = list(previous["survived"]) + list(previous["no_tests"])
        if not patterns:
            print(json.dumps({"module": name, "retry": "no survivors"}))
            return previous
    else:
        patterns = [f"{module}.{mangled_name(f)}__mutmut_*" for f in target.functions]
    _assemble(target, where)
    env = {**os.environ, "MPLBACKEND": "Agg", "EHAS_NO_PLOTS": "1"}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children",
                    str(max_children), *patterns], cwd=where, env=env, check=False)
    elapsed = time.perf_counter() - t0
    status = {k: v for k, v in _results(where).items()
              if not patterns or any(fnmatch.fnmatchcase(k, pat) for pat in patterns)}
    counts: dict[str, int] = {}
    for st in status.values():
        counts[st] = counts.get(st, 0) + 1
    summary = {"module": name, "source": target.source, "tests": list(target.tests),
               "functions": list(target.functions), "deselect": list(target.deselect),
               "retry": retry, "counts": counts,
               "survived": sorted(k for k, v in status.items() if v == "survived"),
               "timeout": sorted(k for k, v in status.items() if v == "timeout"),
               "no_tests": sorted(k for k, v in status.items() if v == "no tests"),
               "seconds": round(elapsed, 1), "loadavg": os.getloadavg()}
    out = work / (f"{name}-retry.json" if retry else f"{name}.json")
    out.write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: summary[k] for k in ("module", "retry", "counts", "seconds")}))
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("modules", nargs="*", help=f"names of MODULES (default {DEFAULT_RUN})")
    ap.add_argument("--work", type=Path, default=Path("/tmp/ehas-mutation"))
    ap.add_argument("--max-children", type=int, default=2)
    ap.add_argument("--list", action="store_true", help="print the known modules and exit")
    ap.add_argument("--retry", action="store_true",
                    help="run again only the survivors of the previous run of each module")
    args = ap.parse_args(argv)
    if args.list:
        for k, t in MODULES.items():
            print(f"{k}: {t.source} <- {', '.join(t.tests)}")
        return 0
    names = args.modules or list(DEFAULT_RUN)
    unknown = [n for n in names if n not in MODULES]
    if unknown:
        print(f"unknown module(s) {unknown}; allowed: {sorted(MODULES)}", file=sys.stderr)
        return 2
    args.work.mkdir(parents=True, exist_ok=True)
    for n in names:
        run_module(n, args.work, args.max_children, args.retry)
    return 0


if __name__ == "__main__":
    sys.exit(main())
