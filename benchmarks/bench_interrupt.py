"""Time from SIGINT / SIGTERM to the exit of ``ehas compare``, and orphans after SIGKILL.

Issue targets: the interrupted study exits 130 within 2 s; no worker outlives a killed
parent.  Each repeat starts a small two-worker comparison, waits until both workers run,
sends the signal and times the exit.  Prints JSON with every repeat, the median and the
maximum, and the machine's load average (the figures are wall times).

Run: ``.venv/bin/python benchmarks/bench_interrupt.py [repeats]``
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SMALL = """[study]
controllers = ["lqr", "skyhook"]
scenarios = ["bump", "iso-C"]
bump_duration = 1.0
iso_duration = 2.0
"""


def children(pid: int) -> list[int]:
    """Direct children of ``pid`` (from /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d))
    return out


def alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def start(folder: Path) -> tuple[subprocess.Popen, list[int]]:
    config = folder / "small.toml"
    config.write_text(SMALL)
    env = dict(os.environ, EHAS_NO_PLOTS="1")
    proc = subprocess.Popen([sys.executable, "-m", "ehas.cli", "compare", "--config",
                             str(config), "--out", str(folder / "out")], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and len(children(proc.pid)) < 3:  # 2 workers + tracker
        time.sleep(0.1)
    time.sleep(1.0)
    return proc, children(proc.pid)


def main(repeats: int) -> dict:
    timings: dict[str, list[float]] = {"SIGINT": [], "SIGTERM": []}
    codes: dict[str, list[int]] = {"SIGINT": [], "SIGTERM": []}
    orphans = []
    for _ in range(repeats):
        for name in ("SIGINT", "SIGTERM"):
            with tempfile.TemporaryDirectory() as tmp:
                proc, _ = start(Path(tmp))
                t0 = time.perf_counter()
                proc.send_signal(getattr(signal, name))
                proc.communicate(timeout=60)
                timings[name].append(time.perf_counter() - t0)
                codes[name].append(proc.returncode)
        with tempfile.TemporaryDirectory() as tmp:
            proc, kids = start(Path(tmp))
            proc.kill()
            proc.wait(10)
            deadline = time.time() + 5
            while time.time() < deadline and any(alive(k) for k in kids):
                time.sleep(0.1)
            orphans.append(sum(alive(k) for k in kids))
    return {
        "repeats": repeats,
        "signal_to_exit_s": {k: {"all": v, "median": statistics.median(v), "max": max(v)}
                             for k, v in timings.items()},
        "exit_codes": codes,
        "orphans_after_sigkill": orphans,
        "target_s": 2.0,
        "load_average": os.getloadavg(),
    }


if __name__ == "__main__":
    print(json.dumps(main(int(sys.argv[1]) if len(sys.argv) > 1 else 3), indent=2))
