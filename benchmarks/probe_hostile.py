"""The hostile-input probe table of issue #16, re-run: every listed CLI probe in a fresh
folder, each one classified as

* ``typed error``: exit 2 (or 1 for a failing check) with one line on stderr, no traceback;
* ``ran``: a probe the issue lists as a run that must work (exit 0, no traceback);
* ``traceback``: a Python traceback on stderr, whatever the exit code;
* ``hang``: still running after the timeout (60 s for a refusal, which must come before
  any work; 900 s for a probe that runs: ``ehas check --quick`` takes 1-3 min loaded);
* ``silent wrong``: exit 0 where the input must be refused, or a write outside ``--out``.

Targets: zero tracebacks, zero hangs, zero silent wrongs.  Prints JSON (every probe, the
counts, the load average: the machine is shared, times are wall times).  The cache probes
of item 1 (a library copied over another's name, a constructor, a truncated or garbage
library) need a compiled cache to tamper with and are tests, not probes:
tests/solvers/test_compile_cache.py.

Run: ``.venv/bin/python benchmarks/probe_hostile.py [WORD ...]`` (only the probes whose
name contains one of the words, when given)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "hostile"
TIMEOUT = {"refuse": 60.0, "run": 900.0, "fail": 900.0}  # [s], by expected outcome

# (item, probe, argv, expected).  Item: the number in the list, or "prop": a case
# the property tests of tests/ehas/test_hostile_cli.py found.  Expected: "refuse" (exit 2),
# "fail" (exit 1: a check row must fail), or "run" (exit 0).
PROBES: list[tuple[str, str, list[str], str]] = [
    ("2", "[study] plant_dt = 2e-7 over 20 s", ["simulate", "--controller", "passive", "--scenario",
                                      "bump", "--config", "{data}/plant_dt_tiny.toml"],
     "refuse"),
    *[("2", f"simulate --duration {d}", ["simulate", "--controller", "passive", "--scenario",
                                          "bump", "--duration", d], "refuse")
      for d in ("1e6", "1e300", "1e308")],
    ("3", "codegen --out ''", ["codegen", "--controller", "lqr", "--no-compile", "--out", ""],
     "refuse"),
    ("3", "codegen --out /", ["codegen", "--controller", "lqr", "--no-compile", "--out", "/"],
     "refuse"),
    ("3", "codegen into a folder with a README.md", ["codegen", "--controller", "lqr",
                                                     "--no-compile", "--out", "{tmp}/full"],
     "refuse"),
    ("3", "codegen with a README.md symlink (--force)",
     ["codegen", "--controller", "lqr", "--no-compile", "--force", "--out", "{tmp}/linked"],
     "refuse"),
    ("4", "compare --out to a file", ["compare", "--controllers", "lqr", "--scenarios", "bump",
                                      "--out", "{tmp}/file"], "refuse"),
    *[("6", f"{opt} {where}", argv, "refuse") for opt, where, argv in (
        ("--out", "a file", ["compare", "--out", "{tmp}/file"]),
        ("--out", "under a file", ["compare", "--out", "{tmp}/file/sub"]),
        ("--out", "a read-only folder", ["compare", "--controllers", "lqr", "--scenarios",
                                         "bump", "--out", "{tmp}/readonly"]),
        ("--plot", "a file", ["simulate", "--controller", "passive", "--scenario", "bump",
                              "--duration", "0.5", "--plot", "{tmp}/file"]),
        ("--plot", "under a file", ["simulate", "--controller", "passive", "--scenario", "bump",
                                    "--duration", "0.5", "--plot", "{tmp}/file/sub"]),
        ("--save", "under a file", ["simulate", "--controller", "passive", "--scenario", "bump",
                                    "--duration", "0.5", "--save", "{tmp}/file/run.npz"]),
        ("--out", "montecarlo to a file", ["montecarlo", "--samples", "1", "--out",
                                           "{tmp}/file"]),
        ("--out", "pareto to a file", ["pareto", "--controllers", "lqr", "--out",
                                       "{tmp}/file"]),
    )],
    ("6", "EHAS_CACHE_DIR set to a file", ["simulate", "--controller", "passive",
                                           "--scenario", "bump", "--duration", "0.5",
                                           "@cache={tmp}/file"], "refuse"),
    ("6", "config not UTF-8", ["check", "--quick", "--config", "{data}/not_utf8.toml"],
     "refuse"),
    ("6", "300-digit integer in TOML", ["simulate", "--controller", "passive", "--scenario",
                                        "bump", "--config", "{data}/seed_300_digits.toml"],
     "refuse"),
    ("6", "[design] horizon = 1e300", ["check", "--quick", "--config",
                                       "{data}/horizon_1e300.toml"], "refuse"),
    ("7", "[design] control_order = 1000", ["check", "--quick", "--config",
                                            "{data}/control_order_1000.toml"], "refuse"),
    ("8", "bump_speed_kmh = 1.0", ["compare", "--controllers", "lqr", "--scenarios", "bump",
                                   "--config", "{data}/bump_speed_1kmh.toml", "--out",
                                   "{tmp}/out"], "refuse"),
    ("9", "seed = 'abc'", ["simulate", "--controller", "passive", "--scenario", "bump",
                           "--config", "{data}/seed_string.toml"], "refuse"),
    ("9", "bump_speed_kmh = true", ["simulate", "--controller", "passive", "--scenario",
                                    "bump", "--config", "{data}/speed_bool.toml"], "refuse"),
    ("9", "--speed 1e9", ["simulate", "--controller", "passive", "--scenario", "bump",
                          "--speed", "1e9"], "refuse"),
    ("9", "--bump-duration 0", ["compare", "--controllers", "lqr", "--scenarios", "bump",
                                "--bump-duration", "0", "--out", "{tmp}/out"], "refuse"),
    ("9", "scenarios = []", ["simulate", "--controller", "passive", "--scenario", "bump",
                             "--config", "{data}/scenarios_empty.toml"], "refuse"),
    ("9", "--save DIR writes inside DIR", ["simulate", "--controller", "passive", "--scenario",
                                           "bump", "--duration", "0.5", "--save",
                                           "{tmp}/empty"], "run"),
    ("9", "--seed -1", ["simulate", "--controller", "passive", "--scenario", "iso-C",
                        "--seed", "-1"], "refuse"),
    ("10", "spool_time_constant = 2e-6 s", ["simulate", "--controller", "lqr", "--scenario",
                                            "bump", "--config", "{data}/spool_fast.toml"],
     "refuse"),
    ("10", "spool_time_constant = 2e-6 s in check", ["check", "--quick", "--config",
                                                     "{data}/spool_fast.toml"], "fail"),
    ("10", "iso-H passive", ["simulate", "--controller", "passive", "--scenario", "iso-H",
                             "--duration", "2"], "run"),
    ("10", "iso-G seed 2 passive", ["simulate", "--controller", "passive", "--scenario",
                                    "iso-G", "--seed", "2", "--duration", "2"], "run"),
    ("10", "--duration 0.0015", ["simulate", "--controller", "passive", "--scenario", "bump",
                                 "--duration", "0.0015"], "refuse"),
    ("prop", "montecarlo --samples 10**30", ["montecarlo", "--samples", str(10 ** 30), "--out",
                                           "{tmp}/mc"], "refuse"),
    ("prop", "pareto --points 10**6", ["pareto", "--controllers", "lqr", "--points",
                                     str(10 ** 6), "--out", "{tmp}/pa"], "refuse"),
    ("prop", "montecarlo --bump-duration 1e300", ["montecarlo", "--samples", "1",
                                                "--bump-duration", "1e300", "--out",
                                                "{tmp}/mc"], "refuse"),
    ("prop", "simulate --controller math:pi", ["simulate", "--controller", "math:pi",
                                             "--scenario", "bump"], "refuse"),
    ("prop", "simulate --scenario math:sqrt", ["simulate", "--controller", "passive",
                                             "--scenario", "math:sqrt"], "refuse"),
]


def _folder(root: Path) -> None:
    (root / "file").write_text("not a folder\n")
    (root / "empty").mkdir()
    (root / "full").mkdir()
    (root / "full" / "README.md").write_text("someone else's\n")
    (root / "linked").mkdir()
    (root / "outside.txt").write_text("must not change\n")
    (root / "linked" / "README.md").symlink_to(root / "outside.txt")
    (root / "readonly").mkdir()
    (root / "readonly").chmod(0o500)
    (root / "cwd").mkdir()


def _tree(root: Path) -> dict[str, float]:
    return {str(p.relative_to(root)): p.lstat().st_mtime for p in root.rglob("*")}


def probe(item: str, name: str, argv: list[str], expected: str) -> dict:
    with tempfile.TemporaryDirectory(prefix="ehas-probe-") as tmp:
        root = Path(tmp)
        _folder(root)
        env = dict(os.environ, EHAS_NO_PLOTS="1", PYTHONDONTWRITEBYTECODE="1")
        args = []
        for a in argv:
            a = a.replace("{tmp}", tmp).replace("{data}", str(DATA))
            if a.startswith("@cache="):
                env["EHAS_CACHE_DIR"] = a[len("@cache="):]
            else:
                args.append(a)
        before = _tree(root)
        start = time.perf_counter()
        try:
            run = subprocess.run([sys.executable, "-m", "ehas.cli", *args], cwd=root / "cwd",
                                 env=env, capture_output=True, text=True,
                                 timeout=TIMEOUT[expected])
            code, err = run.returncode, run.stderr
        except subprocess.TimeoutExpired as exc:
            code, err = None, (exc.stderr or b"").decode(errors="replace") if isinstance(
                exc.stderr, bytes) else (exc.stderr or "")
        seconds = time.perf_counter() - start
        after = _tree(root)
        (root / "readonly").chmod(0o700)
        changed = sorted(k for k in after if k not in before or after[k] != before[k])
        outs = [a for a in args if a.startswith(tmp)]
        stray = [k for k in changed
                 if not any(str(root / k).startswith(o.rstrip("/")) for o in outs)]
        lines = [ln for ln in err.strip().splitlines() if not ln.startswith("stage ")]
    if code is None:
        verdict = "hang"
    elif "Traceback" in err:
        verdict = "traceback"
    elif stray or "outside.txt" in changed:
        verdict = "silent wrong"
    elif expected == "run":
        verdict = "ran" if code == 0 else "typed error" if code in (1, 2) else "traceback"
    elif expected == "fail":
        verdict = "typed error" if code == 1 else "silent wrong" if code == 0 else (
            "typed error" if code == 2 else "traceback")
    else:
        verdict = "silent wrong" if code == 0 else "typed error" if code in (1, 2) else (
            "traceback")
    return {"item": item, "probe": name, "exit": code, "verdict": verdict,
            "seconds": round(seconds, 2), "stderr_lines": len(lines),
            "message": lines[-1][:200] if lines else "", "written_outside": stray}


def main() -> None:
    load_before = os.getloadavg()
    # root writes into a read-only folder: that probe says nothing then
    probes = [p for p in PROBES if not (os.geteuid() == 0 and "read-only" in p[1])
              and (len(sys.argv) < 2 or any(w in p[1] for w in sys.argv[1:]))]
    results = [probe(*p) for p in probes]
    counts: dict[str, int] = {}
    for r in results:
        counts[r["verdict"]] = counts.get(r["verdict"], 0) + 1
    print(json.dumps({"tried": len(results), "counts": counts,
                      "skipped": [p[1] for p in PROBES if p not in probes],
                      "loadavg_before": load_before, "loadavg_after": os.getloadavg(),
                      "probes": results}, indent=2))


if __name__ == "__main__":
    main()
