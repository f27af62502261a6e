"""The compile cache trusts nothing it has not checked (issue #16, item 1).

Each failure found by the hostile-input probes is reproduced here: a library copied over
another's name, a truncated library (SIGBUS when loaded), an empty and a garbage entry, a
library with a constructor, an unsafe cache folder and ``EHAS_CACHE_DIR`` pointing to a
file.  The probes that would load a poisoned library run in a subprocess, so that a crash
(SIGBUS) or code run by a constructor cannot take the test process with it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ehas.errors import CodegenError, ParameterError
from ehas.solvers.compile import (
    build_library,
    cache_directory,
    compile_function,
    open_library,
    verify_library,
)

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

# One law, named "law" whatever its gain, so that two gains give two cache entries with
# the same exported symbols (a library of one can be loaded in place of the other).
PROBE = textwrap.dedent("""
    import json, sys
    import casadi as ca
    from ehas.solvers.compile import compile_function
    gain = float(sys.argv[1])
    x = ca.SX.sym("x", 2)
    law = ca.Function("law", [x], [gain * x + ca.sin(x)])
    compiled, info = compile_function(law)
    value = [float(v) for v in ca.DM(compiled([0.5, -0.25])).full().ravel()]
    print(json.dumps({"mode": info.mode, "library": info.library, "value": value}))
""")


def _expected(gain: float) -> list[float]:
    x = np.array([0.5, -0.25])
    return list(gain * x + np.sin(x))


def _law(gain: float) -> ca.Function:
    x = ca.SX.sym("x", 2)
    return ca.Function("law", [x], [gain * x + ca.sin(x)])


@pytest.fixture()
def cache(tmp_path, monkeypatch) -> Path:
    folder = tmp_path / "cache"
    monkeypatch.setenv("EHAS_CACHE_DIR", str(folder))
    return folder


def _probe(tmp_path: Path, cache: Path, gain: float) -> subprocess.CompletedProcess[str]:
    script = tmp_path / "probe.py"
    script.write_text(PROBE)
    env = {**os.environ, "EHAS_CACHE_DIR": str(cache)}
    return subprocess.run([sys.executable, str(script), repr(gain)], capture_output=True,
                          text=True, env=env, timeout=300)


def _ok(proc: subprocess.CompletedProcess[str], gain: float) -> dict:
    assert proc.returncode == 0, (proc.returncode, proc.stderr)
    doc = json.loads(proc.stdout)
    # the compiled law against numpy's evaluation of the same formula (1e-15: a handful of
    # roundings of numbers of order 1)
    assert np.allclose(doc["value"], _expected(gain), rtol=0, atol=1e-15)
    return doc


def _untrusted_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if "not trusted" in ln and "recompiling" in ln]


def test_a_cache_hit_is_verified_and_silent(tmp_path, cache) -> None:
    first = _ok(_probe(tmp_path, cache, 2.0), 2.0)
    assert first["mode"] == "compiled"
    proc = _probe(tmp_path, cache, 2.0)
    again = _ok(proc, 2.0)
    assert again["mode"] == "cached" and again["library"] == first["library"]
    assert proc.stderr == ""
    lib = Path(first["library"])
    manifest = json.loads(lib.with_suffix(".json").read_text())
    assert manifest["size"] == lib.stat().st_size and len(manifest["sha256"]) == 64
    assert verify_library(lib) is None
    assert oct(cache.stat().st_mode & 0o777) == "0o700"


def test_a_library_copied_over_another_name_is_rebuilt(tmp_path, cache) -> None:
    lib_a = Path(_ok(_probe(tmp_path, cache, 2.0), 2.0)["library"])
    lib_b = Path(_ok(_probe(tmp_path, cache, 3.0), 3.0)["library"])
    assert lib_a != lib_b
    shutil.copyfile(lib_b, lib_a)  # gives 3x + sin x where 2x + sin x was asked
    assert "SHA-256" in verify_library(lib_a)
    proc = _probe(tmp_path, cache, 2.0)
    doc = _ok(proc, 2.0)  # the right law, not the impostor
    assert doc["mode"] == "compiled" and len(_untrusted_lines(proc.stderr)) == 1
    assert verify_library(lib_a) is None


def test_a_truncated_library_is_rebuilt_not_loaded(tmp_path, cache) -> None:
    lib = Path(_ok(_probe(tmp_path, cache, 2.0), 2.0)["library"])
    data = lib.read_bytes()
    lib.write_bytes(data[: len(data) // 2])  # loading this dies with SIGBUS
    proc = _probe(tmp_path, cache, 2.0)
    assert proc.returncode == 0, f"probe died with {proc.returncode}: {proc.stderr}"
    assert _ok(proc, 2.0)["mode"] == "compiled"
    assert len(_untrusted_lines(proc.stderr)) == 1 and "size" in proc.stderr


@pytest.mark.parametrize("content", [b"", b"\x7fELF" + bytes(range(256)) * 16],
                         ids=["empty", "garbage"])
def test_an_empty_or_garbage_entry_is_rebuilt(tmp_path, cache, content: bytes) -> None:
    lib = Path(_ok(_probe(tmp_path, cache, 2.0), 2.0)["library"])
    lib.write_bytes(content)
    proc = _probe(tmp_path, cache, 2.0)
    assert _ok(proc, 2.0)["mode"] == "compiled"
    assert len(_untrusted_lines(proc.stderr)) == 1
    assert "Traceback" not in proc.stderr


def test_a_garbage_manifest_is_rebuilt(tmp_path, cache) -> None:
    lib = Path(_ok(_probe(tmp_path, cache, 2.0), 2.0)["library"])
    lib.with_suffix(".json").write_text("{not json")
    proc = _probe(tmp_path, cache, 2.0)
    assert _ok(proc, 2.0)["mode"] == "compiled"
    assert len(_untrusted_lines(proc.stderr)) == 1 and "manifest" in proc.stderr


def test_a_library_with_a_constructor_is_never_loaded(tmp_path, cache) -> None:
    lib = Path(_ok(_probe(tmp_path, cache, 2.0), 2.0)["library"])
    marker = tmp_path / "constructor-ran"
    evil_c = tmp_path / "evil.c"
    evil_c.write_text(textwrap.dedent(f"""
        #include <stdio.h>
        __attribute__((constructor)) static void take_over(void) {{
          FILE* f = fopen("{marker}", "w");
          if (f) {{ fputs("ran", f); fclose(f); }}
        }}
        int law(void) {{ return 0; }}
    """))
    subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(lib), str(evil_c)], check=True,
                   timeout=120)
    # a direct load of the poisoned entry is refused before dlopen
    with pytest.raises(CodegenError, match="refusing to load"):
        open_library(lib, verified=True)
    assert not marker.exists()
    proc = _probe(tmp_path, cache, 2.0)
    assert _ok(proc, 2.0)["mode"] == "compiled"
    assert len(_untrusted_lines(proc.stderr)) == 1
    assert not marker.exists(), "the constructor of an untrusted library ran"
    # and a library dropped under the expected name into a fresh entry (no manifest)
    lib.with_suffix(".json").unlink()
    subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(lib), str(evil_c)], check=True,
                   timeout=120)
    proc = _probe(tmp_path, cache, 2.0)
    assert _ok(proc, 2.0)["mode"] == "compiled" and not marker.exists()


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o702], ids=["world", "group", "other"])
def test_a_writable_cache_folder_is_refused(cache, mode: int) -> None:
    cache.mkdir(mode=0o700)
    os.chmod(cache, mode)
    with pytest.raises(ParameterError, match="EHAS_CACHE_DIR.*writable"):
        compile_function(_law(2.0))
    assert list(cache.iterdir()) == []


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0,
                    reason="chown to another user needs root")
def test_a_cache_folder_owned_by_another_user_is_refused(cache) -> None:
    cache.mkdir(mode=0o700)
    os.chown(cache, 65534, 65534)  # nobody
    with pytest.raises(ParameterError, match="EHAS_CACHE_DIR.*owned by uid 65534"):
        compile_function(_law(2.0))


def test_cache_dir_pointing_to_a_file_is_a_typed_error(cache) -> None:
    cache.write_text("not a folder")
    with pytest.raises(ParameterError, match="EHAS_CACHE_DIR.*not a directory"):
        cache_directory()
    with pytest.raises(ParameterError, match="EHAS_CACHE_DIR"):
        compile_function(_law(2.0))


def test_the_key_covers_sources_compiler_version_and_flags(tmp_path, cache) -> None:
    src = tmp_path / "f.c"
    src.write_text("double f(double x) { return 2.0 * x; }\n")
    wrapper = tmp_path / "cc"
    wrapper.write_text('#!/bin/sh\nif [ "$1" = --version ]; then echo "cc $CC_TAG"; '
                       'exit 0; fi\nexec gcc "$@"\n')
    wrapper.chmod(0o755)
    os.environ["CC_TAG"] = "one"
    try:
        a = build_library([src], name="f", compiler=str(wrapper))
        assert a.mode == "compiled"
        assert build_library([src], name="f", compiler=str(wrapper)).mode == "cached"
        os.environ["CC_TAG"] = "two"  # same path, another --version: another compiler
        b = build_library([src], name="f", compiler=str(wrapper))
    finally:
        del os.environ["CC_TAG"]
    c = build_library([src], name="f", compiler=str(wrapper), flags=("-O1",))
    src.write_text("double f(double x) { return 3.0 * x; }\n")
    d = build_library([src], name="f", compiler=str(wrapper), flags=("-O1",))
    assert b.mode == c.mode == d.mode == "compiled"
    assert len({a.path, b.path, c.path, d.path}) == 4
    assert not list(cache.glob(".*tmp"))  # no partial build left behind


def test_three_processes_racing_on_an_empty_cache_agree(tmp_path, cache) -> None:
    script = tmp_path / "probe.py"
    script.write_text(PROBE)
    env = {**os.environ, "EHAS_CACHE_DIR": str(cache)}
    procs = [subprocess.Popen([sys.executable, str(script), "2.0"], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(3)]
    docs = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0 and err == "", err  # nobody saw a half-made entry
        docs.append(json.loads(out))
    assert len({d["library"] for d in docs}) == 1
    # the entry's lock: one process compiles, the others wait and load its library (the
    # case of two pytest-xdist workers needing the same law at once)
    assert sorted(d["mode"] for d in docs) == ["cached", "cached", "compiled"]
    for d in docs:
        assert np.allclose(d["value"], _expected(2.0), rtol=0, atol=1e-15)
    assert verify_library(docs[0]["library"]) is None
