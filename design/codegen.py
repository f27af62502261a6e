"""C code export of CasADi control laws, compiled and verified against Python.

A control law is any :class:`casadi.Function` with dense numeric inputs and outputs, for
instance ``(controller_state, plant_state, road) -> (controller_state_next, command)``.
The workflow keeps generating and building apart, as acados does:

1. :func:`export_c` writes a self-contained C99 folder: ``NAME.c`` / ``NAME.h`` (CasADi
   ``CodeGenerator``, common-subexpression elimination, no dynamic allocation, no run-time
   dependence on CasADi), an example program ``main.c`` that replays recorded inputs from a
   CSV file, a ``Makefile`` and a ``CMakeLists.txt`` and a ``README.md`` that documents the
   signature, the order and units of every signal and the work-array sizes.
2. :func:`compile_shared` builds ``libNAME.so``; :func:`build_example` runs ``make``.
3. :func:`load_compiled` (double builds, through :func:`casadi.external`) or
   :func:`load_ctypes` (any build) load the library, and :func:`verify` compares it with
   the Python reference at random or recorded inputs to a stated tolerance.

Constrained MPC solved by OSQP has no CasADi law; :func:`export_osqp` uses OSQP 1.x's own
embedded code generation (vector updates of ``q``, ``l``, ``u``), adds a small C driver and
a CMake project, :func:`compile_osqp` builds it into a shared library and
:func:`verify_osqp` compares the embedded solver with Python OSQP at random vectors.
"""

from __future__ import annotations

import ctypes
import math
import os
import re
import shlex
import shutil
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ehas.errors import CodegenError, ParameterError
from ehas.solvers.compile import NativeFunction
from ehas.solvers.compile import library_build_info as _build_info
from ehas.solvers.compile import library_symbol as _symbol
from ehas.solvers.compile import open_library as _open_library

__all__ = [
    "ExportSettings",
    "SignalDoc",
    "ExportResult",
    "CompiledLaw",
    "OutputError",
    "VerificationReport",
    "OSQPExport",
    "CompiledOSQP",
    "OSQPVerificationReport",
    "float_rtol",
    "undefined_symbols",
    "export_c",
    "compile_shared",
    "load_compiled",
    "load_ctypes",
    "verify",
    "build_example",
    "run_example",
    "export_osqp",
    "compile_osqp",
    "load_osqp",
    "verify_osqp",
]

#: Unit round-off of IEEE-754 binary64 and binary32.
EPS_DOUBLE = 2.0**-53
EPS_FLOAT = 2.0**-24

_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto "
    "if inline int long register restrict return short signed sizeof static struct switch "
    "typedef union unsigned void volatile while main".split()
)
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_ALLOC = re.compile(r"\b(malloc|calloc|realloc|free|alloca)\s*\(")
_TIMEOUT_S = 600.0


def _default_compiler() -> str:
    return os.environ.get("CC", "") or "gcc"


def _check_identifier(quantity: str, value: object) -> None:
    if not isinstance(value, str) or not _IDENT.match(value) or value in _C_KEYWORDS:
        raise ParameterError(
            f"{quantity} = {value!r} is not allowed; expected a C identifier "
            "([A-Za-z_][A-Za-z0-9_]*) that is not a C keyword"
        )


@dataclass(frozen=True)
class ExportSettings:
    """How a law is exported to C and compiled.

    Printing an instance explains every field; each has its own docstring below.
    """

    name: str | None = None
    """C name of the law and prefix of every exported symbol (``NAME``, ``NAME_work``,
    ``libNAME.so``). ``None`` keeps the name of the CasADi Function."""

    precision: str = "double"
    """``"double"`` or ``"float"``: the C type ``casadi_real``. A float build includes
    ``<tgmath.h>`` so that ``sin``, ``sqrt``, ... resolve to ``sinf``, ``sqrtf``, ...;
    literals stay double constants, which are rounded once when assigned."""

    int_type: str = "long long int"
    """C type ``casadi_int`` of the index and work arrays: ``"long long int"`` (CasADi's
    default, required by :func:`load_compiled`) or ``"int"`` (smaller ECUs)."""

    cse: bool = True
    """Common-subexpression elimination when the law is regenerated for export."""

    compiler: str = field(default_factory=_default_compiler)
    """C compiler command; defaults to the environment variable ``CC`` or ``"gcc"``. May
    carry words, e.g. ``"gcc -m64"``."""

    cflags: tuple[str, ...] = ("-O2", "-std=c99", "-Wall")
    """Compiler flags. Do not add ``-ffast-math``: it reorders floating-point operations
    and breaks the stated verification tolerance."""

    def __post_init__(self) -> None:
        if self.name is not None:
            _check_identifier("ExportSettings.name", self.name)
        if self.precision not in ("double", "float"):
            raise ParameterError(
                f"ExportSettings.precision = {self.precision!r} is not allowed; "
                "expected 'double' or 'float'"
            )
        if self.int_type not in ("long long int", "int"):
            raise ParameterError(
                f"ExportSettings.int_type = {self.int_type!r} is not allowed; "
                "expected 'long long int' or 'int'"
            )
        if not isinstance(self.cse, bool):
            raise ParameterError(f"ExportSettings.cse = {self.cse!r} must be a bool")
        if not isinstance(self.compiler, str) or not shlex.split(self.compiler):
            raise ParameterError(
                f"ExportSettings.compiler = {self.compiler!r} is not allowed; "
                "expected a non-empty command such as 'gcc'"
            )
        if isinstance(self.cflags, str) or not all(isinstance(f, str) for f in self.cflags):
            raise ParameterError(
                f"ExportSettings.cflags = {self.cflags!r} is not allowed; "
                "expected a tuple of strings such as ('-O2', '-std=c99')"
            )
        object.__setattr__(self, "cflags", tuple(self.cflags))


@dataclass(frozen=True)
class SignalDoc:
    """Documentation of one block of consecutive input or output elements.

    A list of ``SignalDoc`` tiles the inputs (or outputs) of the law in order: each entry
    covers ``size`` elements and must lie inside one CasADi input (or output); one entry per
    input, or several finer entries per input, are both allowed.
    """

    name: str
    """Name used in the README and as CSV column stem (no commas, quotes or newlines)."""

    size: int
    """Number of elements covered (column-major order inside a matrix signal)."""

    unit: str = "-"
    """SI unit of every element of the block, e.g. ``"m"``, ``"N"``, ``"m/s"``."""

    description: str = ""
    """What the elements are, e.g. ``"body heave, pitch, roll"``."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip() or re.search(
            r"[,\"\n\r|]", self.name
        ):
            raise ParameterError(
                f"SignalDoc.name = {self.name!r} is not allowed; expected a non-empty string "
                "without commas, quotes, '|' or newlines"
            )
        if isinstance(self.size, bool) or not isinstance(self.size, int) or self.size < 1:
            raise ParameterError(
                f"SignalDoc.size = {self.size!r} for {self.name!r} is not allowed; "
                "expected an integer >= 1"
            )
        for fname in ("unit", "description"):
            value = getattr(self, fname)
            if not isinstance(value, str) or re.search(r"[\n\r|]", value):
                raise ParameterError(
                    f"SignalDoc.{fname} = {value!r} for {self.name!r} is not allowed; "
                    "expected a one-line string without '|'"
                )


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_c` wrote and the figures of the exported law."""

    name: str
    """C name of the law."""
    out_dir: Path
    """Export folder."""
    c_file: Path
    """The law, ``NAME.c``."""
    h_file: Path
    """Its header, ``NAME.h``."""
    main_file: Path
    """Example program ``main.c``."""
    makefile: Path
    """``Makefile`` building ``main`` and ``libNAME.so``."""
    cmakelists: Path
    """``CMakeLists.txt`` building the same two targets."""
    readme: Path
    """``README.md`` with signature, order, units and work sizes."""
    example_csv: Path | None
    """``example_inputs.csv`` when example inputs were given."""
    library: Path
    """Where :func:`compile_shared` puts ``libNAME.so``."""
    example_binary: Path
    """Where :func:`build_example` puts ``main``."""
    c_size_bytes: int
    """Size of ``NAME.c`` in bytes."""
    n_instructions: int
    """Number of instructions of the exported CasADi Function."""
    sz_arg: int
    """Length of the ``arg`` pointer array of the C code (``NAME_SZ_ARG``)."""
    sz_res: int
    """Length of the ``res`` pointer array of the C code (``NAME_SZ_RES``)."""
    sz_iw: int
    """Length of the integer work array of the C code (``NAME_SZ_IW``)."""
    sz_w: int
    """Length of the real work array of the C code (``NAME_SZ_W``). It can be smaller than
    ``Function.sz_w()`` because the generated code keeps scalars in local variables."""
    function_work: tuple[int, int, int, int]
    """``(sz_arg, sz_res, sz_iw, sz_w)`` of the CasADi Function (its virtual machine)."""
    input_names: tuple[str, ...]
    """Names of the CasADi inputs, in order."""
    output_names: tuple[str, ...]
    """Names of the CasADi outputs, in order."""
    input_shapes: tuple[tuple[int, int], ...]
    """Shape of each input."""
    output_shapes: tuple[tuple[int, int], ...]
    """Shape of each output."""
    input_columns: tuple[str, ...]
    """CSV column names of ``main``'s input file (all input elements concatenated)."""
    output_columns: tuple[str, ...]
    """CSV column names of ``main``'s output."""
    settings: ExportSettings
    """Settings used."""
    function: ca.Function = field(repr=False)
    """The Function that was exported (renamed, dense, CSE applied): the Python twin."""

    @property
    def n_inputs_total(self) -> int:
        """Total number of input elements (CSV columns of the input file)."""
        return len(self.input_columns)

    @property
    def n_outputs_total(self) -> int:
        """Total number of output elements."""
        return len(self.output_columns)


# ---------------------------------------------------------------------------------------
# Export
# ---------------------------------------------------------------------------------------


def _prepare_function(function: ca.Function, name: str, cse: bool) -> ca.Function:
    """Rename, densify and (optionally) CSE the law; the maths is unchanged."""
    if function.is_a("SXFunction"):
        sym_in = [ca.SX.sym(function.name_in(i), function.sparsity_in(i).shape)
                  for i in range(function.n_in())]
    else:
        sym_in = [ca.MX.sym(function.name_in(i), function.sparsity_in(i).shape)
                  for i in range(function.n_in())]
    args = []
    for i, s in enumerate(sym_in):
        spi = function.sparsity_in(i)
        args.append(s if spi.is_dense() else ca.project(s, spi))
    inline = function.is_a("SXFunction") or function.is_a("MXFunction")
    outs = function.call(args, inline, False) if inline else function.call(args)
    outs = [o if o.sparsity().is_dense() else ca.densify(o) for o in outs]
    opts: dict[str, Any] = {"cse": cse}
    return ca.Function(
        name, sym_in, outs,
        [function.name_in(i) for i in range(function.n_in())],
        [function.name_out(i) for i in range(function.n_out())],
        opts,
    )


def _tile_docs(
    docs: Sequence[SignalDoc] | None, names: list[str], sizes: list[int], kind: str
) -> list[tuple[int, SignalDoc]]:
    """Match documentation blocks to signals; return (signal index, doc) pairs."""
    if docs is None:
        return [(i, SignalDoc(n, s, "-", f"{kind} '{n}' (undocumented)"))
                for i, (n, s) in enumerate(zip(names, sizes, strict=True)) if s > 0]
    docs = list(docs)
    for d in docs:
        if not isinstance(d, SignalDoc):
            raise ParameterError(f"{kind} documentation entry {d!r} must be a SignalDoc")
    total = sum(sizes)
    given = sum(d.size for d in docs)
    if given != total:
        raise ParameterError(
            f"{kind} documentation covers {given} elements; the law has {total} "
            f"({', '.join(f'{n}[{s}]' for n, s in zip(names, sizes, strict=True))})"
        )
    pairs: list[tuple[int, SignalDoc]] = []
    sig, used = 0, 0
    for d in docs:
        while sig < len(sizes) and used == sizes[sig]:
            sig, used = sig + 1, 0
        if used + d.size > sizes[sig]:
            raise ParameterError(
                f"{kind} documentation block {d.name!r} (size {d.size}) straddles the end of "
                f"{kind} '{names[sig]}' (size {sizes[sig]}, {sizes[sig] - used} left); "
                "a block must lie inside one signal"
            )
        pairs.append((sig, d))
        used += d.size
    return pairs


def _columns(pairs: list[tuple[int, SignalDoc]]) -> list[str]:
    cols: list[str] = []
    for _, d in pairs:
        stem = d.name.strip()
        cols.extend([stem] if d.size == 1 else [f"{stem}[{k}]" for k in range(d.size)])
    return cols


def _c_array(name: str, ctype: str, values: Sequence[int]) -> str:
    body = ", ".join(str(v) for v in values) if values else "0"
    return f"static const {ctype} {name}[{max(len(values), 1)}] = {{{body}}};"


def _main_c(name: str, in_sizes: list[int], out_sizes: list[int],
            in_cols: list[str], out_cols: list[str], precision: str) -> str:
    n_in_tot, n_out_tot = sum(in_sizes), sum(out_sizes)
    in_off = np.concatenate(([0], np.cumsum(in_sizes)[:-1])).astype(int).tolist()
    out_off = np.concatenate(([0], np.cumsum(out_sizes)[:-1])).astype(int).tolist()
    fmt = "%.17g" if precision == "double" else "%.9g"
    line_len = 64 * (n_in_tot + 1) + sum(len(c) + 1 for c in in_cols) + 256
    header = ",".join(out_cols)
    return f"""/* Example program for the law {name}, generated by ehas.design.codegen.
 *
 * Reads recorded inputs from a CSV file (one header line, then one row per call; the
 * columns are all input elements concatenated in the order documented in README.md),
 * calls {name} once per row with static work arrays (no dynamic allocation) and writes
 * the outputs as CSV ({fmt}) to stdout or to the file given as second argument.
 *
 *   usage: ./main inputs.csv [outputs.csv]      ("-" reads stdin)
 *   exit:  0 ok, 1 usage / file error, 2 malformed CSV row, 3 the law returned an error
 */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "{name}.h"

#define N_IN {len(in_sizes)}
#define N_OUT {len(out_sizes)}
#define N_IN_TOTAL {n_in_tot}
#define N_OUT_TOTAL {n_out_tot}
#define LINE_LEN {line_len}

{_c_array("in_offset", "int", in_off)}
{_c_array("out_offset", "int", out_off)}

static casadi_real in_buf[N_IN_TOTAL > 0 ? N_IN_TOTAL : 1];
static casadi_real out_buf[N_OUT_TOTAL > 0 ? N_OUT_TOTAL : 1];
static const casadi_real* arg[{name}_SZ_ARG > 0 ? {name}_SZ_ARG : 1];
static casadi_real* res[{name}_SZ_RES > 0 ? {name}_SZ_RES : 1];
static casadi_int iw[{name}_SZ_IW > 0 ? {name}_SZ_IW : 1];
static casadi_real w[{name}_SZ_W > 0 ? {name}_SZ_W : 1];
static char line[LINE_LEN];

/* Parse one CSV row into in_buf; return the number of values read, -1 on a bad field. */
static int parse_row(char* s) {{
  int k = 0;
  char* p = s;
  while (*p != '\\0' && *p != '\\n' && *p != '\\r') {{
    char* end;
    double v;
    if (k >= N_IN_TOTAL) return k + 1;
    errno = 0;
    v = strtod(p, &end);
    if (end == p || errno == ERANGE) return -1;
    in_buf[k++] = (casadi_real)v;
    while (*end == ' ' || *end == '\\t') end++;
    if (*end == ',') {{
      p = end + 1;
    }} else if (*end == '\\0' || *end == '\\n' || *end == '\\r') {{
      p = end;
    }} else {{
      return -1;
    }}
  }}
  return k;
}}

int main(int argc, char** argv) {{
  FILE* in;
  FILE* out = stdout;
  long row = 0;
  int i, k, mem, flag;
  if (argc < 2 || argc > 3) {{
    fprintf(stderr, "usage: %s inputs.csv [outputs.csv]\\n", argv[0]);
    return 1;
  }}
  in = strcmp(argv[1], "-") == 0 ? stdin : fopen(argv[1], "r");
  if (!in) {{
    fprintf(stderr, "cannot open input file '%s'\\n", argv[1]);
    return 1;
  }}
  if (argc == 3) {{
    out = fopen(argv[2], "w");
    if (!out) {{
      fprintf(stderr, "cannot open output file '%s'\\n", argv[2]);
      return 1;
    }}
  }}
  if (!fgets(line, LINE_LEN, in)) {{
    fprintf(stderr, "input file '%s' has no header line\\n", argv[1]);
    return 2;
  }}
  for (i = 0; i < N_IN; ++i) arg[i] = in_buf + in_offset[i];
  for (i = 0; i < N_OUT; ++i) res[i] = out_buf + out_offset[i];
  fprintf(out, "{header}\\n");
  {name}_incref();
  mem = {name}_checkout();
  while (fgets(line, LINE_LEN, in)) {{
    size_t len = strlen(line);
    row++;
    if (len + 1 == LINE_LEN && line[len - 1] != '\\n') {{
      fprintf(stderr, "row %ld: line longer than %d characters\\n", row, LINE_LEN - 2);
      return 2;
    }}
    if (line[0] == '\\n' || line[0] == '\\r' || line[0] == '\\0') continue;
    k = parse_row(line);
    if (k != N_IN_TOTAL) {{
      fprintf(stderr, "row %ld: expected %d numeric values, got %s%d\\n", row, N_IN_TOTAL,
              k < 0 ? "a malformed field after " : "", k < 0 ? 0 : k);
      return 2;
    }}
    flag = {name}(arg, res, iw, w, mem);
    if (flag != 0) {{
      fprintf(stderr, "row %ld: {name} returned %d\\n", row, flag);
      return 3;
    }}
    for (i = 0; i < N_OUT_TOTAL; ++i) {{
      fprintf(out, i + 1 < N_OUT_TOTAL ? "{fmt}," : "{fmt}", (double)out_buf[i]);
    }}
    fprintf(out, "\\n");
  }}
  {name}_release(mem);
  {name}_decref();
  if (in != stdin) fclose(in);
  if (out != stdout) fclose(out);
  return 0;
}}
"""


def _makefile(name: str, settings: ExportSettings) -> str:
    flags = " ".join(shlex.quote(f) for f in settings.cflags)
    return f"""# Build the law {name}: `make` gives ./main (CSV replay) and lib{name}.so.
# Override on the command line, e.g. `make CC=arm-none-eabi-gcc CFLAGS="-O2 -std=c99"`.
CC = {settings.compiler}
CFLAGS = {flags}
LDLIBS = -lm

.PHONY: all clean
all: main lib{name}.so

main: main.c {name}.c {name}.h
\t$(CC) $(CFLAGS) -o $@ main.c {name}.c $(LDLIBS)

lib{name}.so: {name}.c {name}.h
\t$(CC) $(CFLAGS) -fPIC -shared -o $@ {name}.c $(LDLIBS)

clean:
\trm -f main lib{name}.so
"""


def _cmakelists(name: str) -> str:
    return f"""# Build the law {name} with CMake: lib{name}.so and the CSV replay program main.
cmake_minimum_required(VERSION 3.10)
project({name} C)
set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)  # -std=c99, not gnu99: no FMA contraction across statements
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
add_library({name} SHARED {name}.c)
target_link_libraries({name} m)
add_executable(main main.c {name}.c)
target_link_libraries(main m)
"""


def _readme(res: ExportResult, in_pairs: list[tuple[int, SignalDoc]],
            out_pairs: list[tuple[int, SignalDoc]]) -> str:
    n = res.name
    real = res.settings.precision
    sig_in = ", ".join(f"{nm}[{r}x{c}]" for nm, (r, c) in
                       zip(res.input_names, res.input_shapes, strict=True))
    sig_out = ", ".join(f"{nm}[{r}x{c}]" for nm, (r, c) in
                        zip(res.output_names, res.output_shapes, strict=True))

    def table(pairs: list[tuple[int, SignalDoc]], names: tuple[str, ...], kind: str) -> str:
        rows = [f"| CSV columns | `{kind}[i]` | elements | name | unit | description |",
                "|---|---|---|---|---|---|"]
        col = 0
        within = [0] * len(names)
        for sig, d in pairs:
            a = within[sig]
            rows.append(
                f"| {col}–{col + d.size - 1} | `{kind}[{sig}]` ({names[sig]}) | "
                f"{a}–{a + d.size - 1} | {d.name} | {d.unit} | {d.description} |"
            )
            within[sig] += d.size
            col += d.size
        return "\n".join(rows)

    return f"""# `{n}`: exported control law

Generated by `ehas.design.codegen` with CasADi {ca.__version__}. Self-contained C99: no
CasADi at run time, no dynamic allocation, only `<math.h>`{' and `<tgmath.h>`'
if real == 'float' else ''}.

## Signature

```
{n}: ({sig_in}) -> ({sig_out})
int {n}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
```

- `casadi_real` is `{real}`, `casadi_int` is `{res.settings.int_type}`.
- Return value 0 means success.
- Every signal is a dense column-major array (matrix element (r, c) at index r + c·nrow).
- Number of instructions: {res.n_instructions}; size of `{n}.c`: {res.c_size_bytes} bytes.

## Inputs, in order

{table(in_pairs, res.input_names, "arg")}

## Outputs, in order

{table(out_pairs, res.output_names, "res")}

## Work arrays

| macro | value | meaning |
|---|---|---|
| `{n}_SZ_ARG` | {res.sz_arg} | length of `arg` (pointers to the inputs, then scratch) |
| `{n}_SZ_RES` | {res.sz_res} | length of `res` (pointers to the outputs, then scratch) |
| `{n}_SZ_IW` | {res.sz_iw} | length of the integer work array `iw` |
| `{n}_SZ_W` | {res.sz_w} | length of the real work array `w` |

These are the sizes of the generated C code (also returned by `{n}_work`). The CasADi
Function's own sizes (`sz_arg, sz_res, sz_iw, sz_w` = {", ".join(map(str, res.function_work))})
can be larger: the generated code keeps scalar intermediates in local variables.

## Build

```
make            # ./main and lib{n}.so with CC={res.settings.compiler}
make CC=arm-none-eabi-gcc CFLAGS="-O2 -std=c99 -mcpu=cortex-m4"   # cross build of main
cmake -S . -B build && cmake --build build    # the same with CMake
./main inputs.csv [outputs.csv]
```

`inputs.csv` has a header line and one row per call; its {res.n_inputs_total} columns are
all input elements concatenated in the order above. `main` prints one header line
(`{",".join(res.output_columns)}`) and one row per call.

## Calling the law from your own code

```c
#include "{n}.h"

static const casadi_real* arg[{n}_SZ_ARG];
static casadi_real* res[{n}_SZ_RES];
static casadi_int iw[{n}_SZ_IW > 0 ? {n}_SZ_IW : 1];
static casadi_real w[{n}_SZ_W > 0 ? {n}_SZ_W : 1];

/* once */
{n}_incref();
int mem = {n}_checkout();

/* every sample period: point arg[i] at input i and res[i] at output i */
arg[0] = my_input_0;      /* ... one pointer per input  */
res[0] = my_output_0;     /* ... one pointer per output */
if ({n}(arg, res, iw, w, mem) != 0) {{ /* handle the error */ }}

/* at shutdown */
{n}_release(mem);
{n}_decref();
```

A null `arg[i]` is read as zeros; a null `res[i]` skips that output. The work arrays may
be shared between laws that do not run concurrently; they need no initialisation.
"""


def export_c(
    function: ca.Function,
    out_dir: str | os.PathLike[str],
    *,
    settings: ExportSettings | None = None,
    inputs: Sequence[SignalDoc] | None = None,
    outputs: Sequence[SignalDoc] | None = None,
    example_inputs_csv: np.ndarray | None = None,
) -> ExportResult:
    """Write a self-contained C99 export of a CasADi law.

    Parameters
    ----------
    function : casadi.Function
        The law. Any Function with numeric inputs and outputs; sparse signals are
        exported dense (structural zeros become explicit zeros).
    out_dir : path-like
        Folder to write; created if needed. Existing files of the same names are replaced.
    settings : ExportSettings, optional
        Name, precision, CSE, compiler and flags (defaults: ``ExportSettings()``).
    inputs, outputs : sequence of SignalDoc, optional
        Documentation tiling the inputs / outputs in order (name, size, SI unit,
        description). ``None`` documents each signal by its CasADi name, unit ``"-"``.
    example_inputs_csv : numpy.ndarray, optional
        ``(n_calls, n_inputs_total)`` inputs written as ``example_inputs.csv`` for ``main``.

    Returns
    -------
    ExportResult
        Paths, size of ``NAME.c`` in bytes, number of instructions and work sizes.

    Raises
    ------
    ParameterError
        Bad settings, documentation that does not tile the signals, bad example inputs.
    CodegenError
        CasADi cannot generate the law or the generated code allocates memory.
    """
    settings = ExportSettings() if settings is None else settings
    if not isinstance(settings, ExportSettings):
        raise ParameterError(f"settings = {settings!r} must be an ExportSettings")
    if not isinstance(function, ca.Function):
        raise ParameterError(
            f"function = {type(function).__name__} is not allowed; expected a casadi.Function"
        )
    name = settings.name or function.name()
    _check_identifier("law name (ExportSettings.name or Function name)", name)
    try:
        law = _prepare_function(function, name, settings.cse)
    except RuntimeError as exc:
        raise CodegenError(f"cannot prepare Function '{function.name()}' for export: {exc}") \
            from exc
    in_names = [law.name_in(i) for i in range(law.n_in())]
    out_names = [law.name_out(i) for i in range(law.n_out())]
    in_sizes = [law.numel_in(i) for i in range(law.n_in())]
    out_sizes = [law.numel_out(i) for i in range(law.n_out())]
    in_pairs = _tile_docs(inputs, in_names, in_sizes, "input")
    out_pairs = _tile_docs(outputs, out_names, out_sizes, "output")
    in_cols, out_cols = _columns(in_pairs), _columns(out_pairs)
    if len(set(in_cols)) != len(in_cols) or len(set(out_cols)) != len(out_cols):
        raise ParameterError(
            "signal documentation gives duplicate CSV column names; use distinct "
            f"SignalDoc names (inputs {in_cols}, outputs {out_cols})"
        )
    if example_inputs_csv is not None:
        ex = np.asarray(example_inputs_csv, dtype=float)
        if ex.ndim == 1:
            ex = ex.reshape(1, -1)
        if ex.ndim != 2 or ex.shape[1] != sum(in_sizes):
            raise ParameterError(
                f"example_inputs_csv has shape {np.shape(example_inputs_csv)}; expected "
                f"(n_calls, {sum(in_sizes)})"
            )
        if not np.all(np.isfinite(ex)):
            raise ParameterError("example_inputs_csv contains NaN or inf; only finite values")

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CodegenError(f"cannot create export folder '{out}': {exc}") from exc
    c_file, h_file = out / f"{name}.c", out / f"{name}.h"
    opts = {
        "with_header": True,
        "with_mem": False,
        "main": False,
        "mex": False,
        "casadi_real": settings.precision,
        "casadi_int": settings.int_type,
    }
    try:
        cg = ca.CodeGenerator(f"{name}.c", opts)
        cg.add(law)
        cg.generate(str(out) + os.sep)
    except RuntimeError as exc:
        raise CodegenError(f"CasADi could not generate C code for '{name}': {exc}") from exc
    source = c_file.read_text()
    if settings.precision == "float":
        source = source.replace(
            "#include <math.h>\n",
            "#include <math.h>\n/* float build: type-generic maths, sin -> sinf, ... */\n"
            "#include <tgmath.h>\n",
            1,
        )
        c_file.write_text(source)
    hit = _ALLOC.search(source)
    if hit:
        raise CodegenError(
            f"generated code for '{name}' calls {hit.group(1)}(); an ECU export must not "
            "allocate memory (remove external or solver calls from the law)"
        )
    if "#include <casadi" in source:
        raise CodegenError(f"generated code for '{name}' includes CasADi headers")

    header = h_file.read_text()
    work = {}
    for key in ("ARG", "RES", "IW", "W"):
        found = re.search(rf"#define {name}_SZ_{key} (\d+)", header)
        if not found:
            raise CodegenError(f"generated header '{h_file}' lacks {name}_SZ_{key}")
        work[key] = int(found.group(1))
    main_file = out / "main.c"
    main_file.write_text(_main_c(name, in_sizes, out_sizes, in_cols, out_cols,
                                 settings.precision))
    makefile = out / "Makefile"
    makefile.write_text(_makefile(name, settings))
    cmakelists = out / "CMakeLists.txt"
    cmakelists.write_text(_cmakelists(name))
    example_csv = None
    if example_inputs_csv is not None:
        example_csv = out / "example_inputs.csv"
        _write_csv(example_csv, in_cols, ex)

    result = ExportResult(
        name=name, out_dir=out, c_file=c_file, h_file=h_file, main_file=main_file,
        makefile=makefile, cmakelists=cmakelists, readme=out / "README.md",
        example_csv=example_csv, library=out / f"lib{name}.so", example_binary=out / "main",
        c_size_bytes=c_file.stat().st_size, n_instructions=int(law.n_instructions()),
        sz_arg=work["ARG"], sz_res=work["RES"], sz_iw=work["IW"], sz_w=work["W"],
        function_work=(int(law.sz_arg()), int(law.sz_res()), int(law.sz_iw()),
                       int(law.sz_w())),
        input_names=tuple(in_names), output_names=tuple(out_names),
        input_shapes=tuple(law.size_in(i) for i in range(law.n_in())),
        output_shapes=tuple(law.size_out(i) for i in range(law.n_out())),
        input_columns=tuple(in_cols), output_columns=tuple(out_cols),
        settings=settings, function=law,
    )
    result.readme.write_text(_readme(result, in_pairs, out_pairs))
    return result


def _write_csv(path: Path, columns: Sequence[str], data: np.ndarray) -> None:
    lines = [",".join(columns)]
    lines.extend(",".join(repr(float(v)) for v in row) for row in data)
    path.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------
# Building
# ---------------------------------------------------------------------------------------


def _resolve_tool(command: str, what: str, hint: str) -> list[str]:
    words = shlex.split(command)
    if not words or shutil.which(words[0]) is None:
        raise CodegenError(f"{what} '{command}' not found; {hint}")
    return words


def _run(cmd: list[str], cwd: Path, what: str) -> subprocess.CompletedProcess[str]:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True,
                              timeout=_TIMEOUT_S, check=False)
    except FileNotFoundError as exc:
        raise CodegenError(f"{what}: program '{cmd[0]}' not found ({exc})") from exc
    except subprocess.TimeoutExpired as exc:
        raise CodegenError(f"{what} took longer than {_TIMEOUT_S:.0f} s: {' '.join(cmd)}") \
            from exc
    except OSError as exc:
        raise CodegenError(f"{what} could not run '{' '.join(cmd)}': {exc}") from exc
    if proc.returncode != 0:
        raise CodegenError(
            f"{what} failed (exit {proc.returncode}): {' '.join(cmd)}\n"
            f"--- stderr ---\n{proc.stderr.strip()}\n--- stdout ---\n{proc.stdout.strip()}"
        )
    return proc


def compile_shared(export: ExportResult, *, settings: ExportSettings | None = None) -> Path:
    """Build ``libNAME.so`` from an export with the system C compiler.

    Parameters
    ----------
    export : ExportResult
        What :func:`export_c` returned.
    settings : ExportSettings, optional
        Compiler and flags to use (precision and name are fixed by the export); defaults
        to the export's settings.

    Returns
    -------
    pathlib.Path
        The shared library.

    Raises
    ------
    CodegenError
        The compiler is not found (``"C compiler 'xyz' not found; set CC or install
        gcc"``) or fails; the message contains its stderr.
    """
    settings = export.settings if settings is None else settings
    cc = _resolve_tool(settings.compiler, "C compiler", "set CC or install gcc")
    cmd = [*cc, *settings.cflags, "-fPIC", "-shared", "-o", export.library.name,
           export.c_file.name, "-lm"]
    _run(cmd, export.out_dir, f"compiling {export.c_file.name}")
    return export.library


def build_example(export: ExportResult) -> Path:
    """Run ``make`` in the export folder; return the path of the example program ``main``.

    Raises
    ------
    CodegenError
        ``make`` is not installed or fails; the message contains make's output.
    """
    mk = _resolve_tool("make", "build tool", "install make")
    _resolve_tool(export.settings.compiler, "C compiler", "set CC or install gcc")
    _run([*mk, "main", export.library.name], export.out_dir, "make")
    return export.example_binary


def run_example(export: ExportResult, inputs: np.ndarray) -> np.ndarray:
    """Replay inputs through the compiled example program and parse its output.

    Parameters
    ----------
    export : ExportResult
        An export whose ``main`` was built by :func:`build_example`.
    inputs : numpy.ndarray
        ``(n_calls, n_inputs_total)`` inputs, columns in the documented order.

    Returns
    -------
    numpy.ndarray
        ``(n_calls, n_outputs_total)`` outputs.
    """
    x = np.asarray(inputs, dtype=float)
    if x.ndim == 1:
        x = x.reshape(1, -1)
    if x.ndim != 2 or x.shape[1] != export.n_inputs_total:
        raise ParameterError(
            f"inputs has shape {np.shape(inputs)}; expected (n_calls, {export.n_inputs_total})"
        )
    if not np.all(np.isfinite(x)):
        raise ParameterError("inputs contains NaN or inf; only finite values are allowed")
    if not export.example_binary.exists():
        raise CodegenError(f"example program '{export.example_binary}' not built; "
                           "call build_example first")
    csv_in = export.out_dir / "run_inputs.csv"
    _write_csv(csv_in, export.input_columns, x)
    proc = _run([str(export.example_binary.resolve()), csv_in.name], export.out_dir,
                "running the example program")
    lines = proc.stdout.strip().splitlines()
    if not lines or lines[0].split(",") != list(export.output_columns):
        raise CodegenError(f"example program printed an unexpected header: {lines[:1]!r}")
    if export.n_outputs_total == 0:
        return np.zeros((len(lines) - 1, 0))
    out = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]], dtype=float)
    if out.shape != (x.shape[0], export.n_outputs_total):
        raise CodegenError(
            f"example program returned {out.shape} values; expected "
            f"({x.shape[0]}, {export.n_outputs_total})"
        )
    return out


# ---------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------


def load_compiled(path: str | os.PathLike[str], name: str) -> ca.Function:
    """Load a compiled double-precision law as a CasADi Function (``casadi.external``).

    Raises
    ------
    CodegenError
        The library is missing, lacks the symbol, or is a float / ``int`` build, which
        ``casadi.external`` would misread silently (use :func:`load_ctypes` for those).
    """
    _check_identifier("name", name)
    lib = _open_library(path)
    real_size, int_size = _build_info(lib, name, path)
    if real_size != 8 or int_size != 8:
        raise CodegenError(
            f"library '{path}' has sizeof(casadi_real) = {real_size} and sizeof(casadi_int) "
            f"= {int_size}; casadi.external needs 8 and 8 (double, long long). Use "
            "load_ctypes for float or int builds"
        )
    try:
        return ca.external(name, str(Path(path).resolve()))
    except RuntimeError as exc:
        raise CodegenError(f"casadi.external could not load '{name}' from '{path}': {exc}") \
            from exc


CompiledLaw = NativeFunction
"""A compiled law called through ``ctypes`` (double, float and int builds); it lives in
:mod:`ehas.solvers.compile`, where the simulator uses it too."""


def load_ctypes(path: str | os.PathLike[str], name: str) -> CompiledLaw:
    """Load a compiled law (any precision) through ``ctypes``; see :class:`CompiledLaw`."""
    _check_identifier("name", name)
    return CompiledLaw(path, name)


# ---------------------------------------------------------------------------------------
# Verification
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OutputError:
    """Agreement of one output over all samples."""

    name: str
    """Output name."""
    max_abs_error: float
    """max |compiled - reference| over samples and elements."""
    max_rel_error: float
    """max |compiled - reference| / |reference| over elements with reference != 0."""
    worst_sample: int
    """Index of the sample with the largest error relative to the allowed error."""
    worst_ratio: float
    """Largest error / (atol + rtol |reference|); above 1 means out of tolerance."""
    atol: float
    """Absolute tolerance used for this output."""
    passed: bool
    """Whether every element is within tolerance."""


@dataclass(frozen=True)
class VerificationReport:
    """Result of :func:`verify`."""

    n_samples: int
    """Number of samples compared."""
    rtol: float
    """Relative tolerance used."""
    precision: str
    """Precision of the compiled law."""
    outputs: tuple[OutputError, ...]
    """Per-output figures."""
    passed: bool
    """Whether all outputs are within tolerance."""

    @property
    def max_abs_error(self) -> float:
        """Largest absolute error over all outputs."""
        return max((o.max_abs_error for o in self.outputs), default=0.0)

    @property
    def max_rel_error(self) -> float:
        """Largest relative error over all outputs."""
        return max((o.max_rel_error for o in self.outputs), default=0.0)

    def summary(self) -> str:
        """One line per output with its figures."""
        lines = [f"verification ({self.precision}, {self.n_samples} samples, rtol "
                 f"{self.rtol:.3g}): {'PASS' if self.passed else 'FAIL'}"]
        lines += [
            f"  {o.name}: max abs {o.max_abs_error:.3e}, max rel {o.max_rel_error:.3e}, "
            f"atol {o.atol:.3e}, worst sample {o.worst_sample} at {o.worst_ratio:.3g}x "
            f"allowed -> {'ok' if o.passed else 'OUT OF TOLERANCE'}"
            for o in self.outputs
        ]
        return "\n".join(lines)


def float_rtol(function: ca.Function | int) -> float:
    r"""Relative tolerance of a float build against the double reference.

    .. math::

        \mathrm{rtol} = 4\, N\, u_f, \qquad u_f = 2^{-24},

    with :math:`N` the number of instructions. Each instruction rounds once in binary32
    (relative error at most :math:`u_f`; the glibc float ``sinf``/``expf``/... stay within
    2 ulp, i.e. :math:`2 u_f`, hence a safety factor 2 over that), and a first-order
    forward-error analysis of a straight-line program of :math:`N` roundings gives a
    relative error bound :math:`\gamma_N \approx N u_f` in units of the output's
    magnitude when the law is well conditioned. The reference is evaluated at the inputs
    rounded to float, so the error of representing the inputs (the condition of the law)
    is not charged to the build. :func:`verify` measures errors with
    ``atol = rtol * max|reference|`` per output, so cancellation to near zero inside one
    output is judged relative to that output's scale. A law whose intermediates are much
    larger than its outputs (condition >> N) fails this test, which is the right answer:
    its float build is not accurate. Measured on the test laws of ``tests/design`` and on
    the 676-instruction benchmark law, the worst error is 1e-3..1e-2 of this bound, so
    the bound is safe and still catches a change of the law by more than ``rtol``.
    """
    n = function if isinstance(function, int) else int(function.n_instructions())
    return 4.0 * max(n, 1) * EPS_FLOAT


def _as_inputs(sample: Any, n_in: int, k: int) -> list[np.ndarray]:
    if n_in == 1 and not isinstance(sample, list | tuple):
        sample = [sample]
    if not isinstance(sample, list | tuple) or len(sample) != n_in:
        raise ParameterError(f"sample {k} must be a sequence of {n_in} arrays (one per input)")
    arrays = [np.asarray(a, dtype=float) for a in sample]
    for i, a in enumerate(arrays):
        if not np.all(np.isfinite(a)):
            raise ParameterError(f"sample {k}, input {i} contains NaN or inf")
    return arrays


def verify(
    reference: ca.Function,
    compiled: ca.Function | CompiledLaw,
    samples: Sequence[Sequence[np.ndarray]] | Callable[[np.random.Generator], Any],
    *,
    n: int = 1000,
    rtol: float | None = None,
    atol: float | None = None,
    seed: int = 0,
    raise_on_fail: bool = True,
) -> VerificationReport:
    """Compare a compiled law with its Python reference.

    Each output element passes when :math:`|c - r| \\le \\mathrm{atol} + \\mathrm{rtol}|r|`.

    Parameters
    ----------
    reference : casadi.Function
        The Python twin (``ExportResult.function`` or the original law).
    compiled : casadi.Function or CompiledLaw
        From :func:`load_compiled` or :func:`load_ctypes`.
    samples : sequence or callable
        Either recorded samples (each a sequence of one array per input), or a callable
        ``rng -> sample`` called ``n`` times with ``numpy.random.default_rng(seed)``.
    n : int
        Number of random samples (ignored for recorded samples).
    rtol : float, optional
        Default ``1e-12`` for double builds: the C code performs the same operations in
        the same order as CasADi's virtual machine, compiled at ``-O2`` without
        ``-ffast-math`` and, with ``-std=c99``, without FMA contraction, so the results
        agree to the last bit on the same libm; 1e-12 (about 4500 ulp) leaves room for a
        different libm or FMA contraction on other targets while still catching any real
        change of the law. For float builds the default is :func:`float_rtol` and the
        reference is evaluated at the inputs rounded to float.
    atol : float, optional
        Default ``rtol * max|reference|`` of each output over all samples (the output's
        scale), or ``rtol`` when that output is identically zero.
    seed : int
        Seed of the random generator for a callable ``samples``.
    raise_on_fail : bool
        Raise :class:`CodegenError` with the figures when out of tolerance.

    Returns
    -------
    VerificationReport
    """
    precision = getattr(compiled, "precision", "double")
    if rtol is None:
        rtol = 1e-12 if precision == "double" else float_rtol(reference)
    if not (isinstance(rtol, int | float) and math.isfinite(rtol) and rtol > 0):
        raise ParameterError(f"rtol = {rtol!r} is not allowed; expected a finite number > 0")
    if atol is not None and not (isinstance(atol, int | float) and math.isfinite(atol)
                                 and atol >= 0):
        raise ParameterError(f"atol = {atol!r} is not allowed; expected a finite number >= 0")
    if reference.n_in() != compiled.n_in() or reference.n_out() != compiled.n_out():
        raise CodegenError(
            f"reference has {reference.n_in()} inputs / {reference.n_out()} outputs, compiled "
            f"has {compiled.n_in()} / {compiled.n_out()}"
        )
    if callable(samples):
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ParameterError(f"n = {n!r} is not allowed; expected an integer >= 1")
        rng = np.random.default_rng(seed)
        sample_list = [samples(rng) for _ in range(n)]
    else:
        sample_list = list(samples)
        if not sample_list:
            raise ParameterError("samples is empty; give at least one sample")
    n_out = reference.n_out()
    refs: list[list[np.ndarray]] = [[] for _ in range(n_out)]
    comps: list[list[np.ndarray]] = [[] for _ in range(n_out)]
    for k, s in enumerate(sample_list):
        x = _as_inputs(s, reference.n_in(), k)
        if precision == "float":
            x = [a.astype(np.float32).astype(np.float64) for a in x]
        r = reference(*x)
        c = compiled(*x)
        r = [r] if n_out == 1 and not isinstance(r, list | tuple) else r
        c = [c] if n_out == 1 and not isinstance(c, list | tuple) else c
        for j in range(n_out):
            rj = np.asarray(r[j], dtype=float).ravel(order="F")
            cj = np.asarray(c[j], dtype=float).ravel(order="F")
            if rj.shape != cj.shape:
                raise CodegenError(
                    f"output {j} has {rj.size} elements in the reference and {cj.size} compiled"
                )
            if not np.all(np.isfinite(rj)):
                raise CodegenError(f"reference output {j} is not finite at sample {k}")
            refs[j].append(rj)
            comps[j].append(cj)
    results = []
    for j in range(n_out):
        name = reference.name_out(j)
        if not refs[j] or refs[j][0].size == 0:
            results.append(OutputError(name, 0.0, 0.0, 0, 0.0, 0.0, True))
            continue
        r_all, c_all = np.array(refs[j]), np.array(comps[j])
        scale = float(np.max(np.abs(r_all)))
        a_j = atol if atol is not None else (rtol * scale if scale > 0 else rtol)
        err = np.abs(c_all - r_all)
        err = np.where(np.isfinite(c_all), err, np.inf)
        allowed = a_j + rtol * np.abs(r_all)
        ratio = np.where(allowed > 0, err / np.where(allowed > 0, allowed, 1.0),
                         np.where(err > 0, np.inf, 0.0))
        per_sample = ratio.max(axis=1)
        nz = np.abs(r_all) > 0
        rel = float(np.max(err[nz] / np.abs(r_all[nz]))) if np.any(nz) else 0.0
        worst = int(np.argmax(per_sample))
        results.append(OutputError(
            name=name, max_abs_error=float(err.max()), max_rel_error=rel,
            worst_sample=worst, worst_ratio=float(per_sample[worst]), atol=float(a_j),
            passed=bool(per_sample[worst] <= 1.0),
        ))
    report = VerificationReport(
        n_samples=len(sample_list), rtol=float(rtol), precision=precision,
        outputs=tuple(results), passed=all(o.passed for o in results),
    )
    if raise_on_fail and not report.passed:
        raise CodegenError(report.summary())
    return report


# ---------------------------------------------------------------------------------------
# OSQP embedded code
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OSQPExport:
    """What :func:`export_osqp` wrote."""

    prefix: str
    """Prefix of the generated files and symbols (``PREFIX_workspace.c``, ``PREFIX_solve``)."""
    out_dir: Path
    """Export folder (OSQP sources, workspace, driver, CMakeLists.txt)."""
    n: int
    """Number of decision variables."""
    m: int
    """Number of constraints."""
    settings: dict[str, Any] = field(repr=False)
    """OSQP settings used for the embedded solver and its Python twin."""
    problem: dict[str, Any] = field(repr=False)
    """The problem data (P upper triangle, q, A, l, u)."""
    library: Path
    """Where :func:`compile_osqp` puts the shared library."""


def _vec(data: dict[str, Any], key: str, size: int, allow_inf: bool) -> np.ndarray:
    v = np.asarray(data[key], dtype=float).ravel()
    if v.size != size:
        raise ParameterError(f"problem_data['{key}'] has {v.size} elements; expected {size}")
    if np.any(np.isnan(v)) or (not allow_inf and not np.all(np.isfinite(v))):
        raise ParameterError(
            f"problem_data['{key}'] contains NaN{'' if allow_inf else ' or inf'}; "
            f"only {'numbers or +-inf' if allow_inf else 'finite numbers'} are allowed"
        )
    return v


def _check_problem(problem_data: dict[str, Any]) -> dict[str, Any]:
    if not isinstance(problem_data, dict):
        raise ParameterError("problem_data must be a dict with keys P, q, A, l, u")
    missing = [k for k in ("P", "q", "A", "l", "u") if k not in problem_data]
    if missing:
        raise ParameterError(f"problem_data lacks {missing}; expected keys P, q, A, l, u")
    P = sp.csc_matrix(problem_data["P"], dtype=float)
    A = sp.csc_matrix(problem_data["A"], dtype=float)
    n = P.shape[0]
    if P.shape != (n, n):
        raise ParameterError(f"problem_data['P'] has shape {P.shape}; expected square")
    if A.shape[1] != n:
        raise ParameterError(f"problem_data['A'] has shape {A.shape}; expected (m, {n})")
    for key, M in (("P", P), ("A", A)):
        if not np.all(np.isfinite(M.data)):
            raise ParameterError(f"problem_data['{key}'] contains NaN or inf")
    m = A.shape[0]
    q = _vec(problem_data, "q", n, False)
    lo = _vec(problem_data, "l", m, True)
    up = _vec(problem_data, "u", m, True)
    if np.any(lo > up):
        i = int(np.argmax(lo > up))
        raise ParameterError(f"problem_data l[{i}] = {lo[i]} > u[{i}] = {up[i]}; need l <= u")
    return {"P": sp.triu(P, format="csc"), "q": q, "A": A, "l": lo, "u": up}


def _osqp_settings(settings: dict[str, Any]) -> dict[str, Any]:
    if not isinstance(settings, dict):
        raise ParameterError(f"settings = {settings!r} must be a dict of OSQP settings")
    s = dict(settings)
    if s.get("adaptive_rho", False):
        raise ParameterError(
            f"settings['adaptive_rho'] = {s['adaptive_rho']!r} is not allowed; embedded "
            "OSQP with vector updates cannot refactor the KKT matrix, so it must be False"
        )
    s["adaptive_rho"] = False
    s["verbose"] = False
    return s


def _new_solver(problem: dict[str, Any], settings: dict[str, Any]) -> Any:
    import osqp

    solver = osqp.OSQP()
    try:
        solver.setup(problem["P"], problem["q"], problem["A"], problem["l"], problem["u"],
                     **settings)
    except (ValueError, TypeError) as exc:
        raise ParameterError(f"OSQP rejected the problem or settings: {exc}") from exc
    return solver


def _driver_c(prefix: str, n: int, m: int) -> str:
    return f"""/* Flat C interface to the embedded OSQP solver {prefix}, generated by ehas. */
#include "osqp.h"
#include "{prefix}_workspace.h"

#define {prefix.upper()}_N {n}
#define {prefix.upper()}_M {m}

int {prefix}_n(void) {{ return {prefix.upper()}_N; }}
int {prefix}_m(void) {{ return {prefix.upper()}_M; }}
int {prefix}_float_size(void) {{ return (int)sizeof(OSQPFloat); }}
int {prefix}_int_size(void) {{ return (int)sizeof(OSQPInt); }}

/* Reset the iterates x, z, y to zero, as after setup (the next solve starts cold). */
void {prefix}_cold_start(void) {{ osqp_cold_start(&{prefix}_solver); }}

/* Update q, l, u (NULL keeps a vector), solve, copy x (n) and y (m).
 * Returns OSQP's error flag (0 ok); *status is OSQP's status_val (1 solved). */
int {prefix}_solve(const OSQPFloat* q, const OSQPFloat* l, const OSQPFloat* u,
                   OSQPFloat* x, OSQPFloat* y, OSQPInt* iter, OSQPInt* status) {{
  OSQPInt i, flag;
  flag = osqp_update_data_vec(&{prefix}_solver, q, l, u);
  if (flag) return (int)flag;
  flag = osqp_solve(&{prefix}_solver);
  for (i = 0; i < {prefix.upper()}_N; ++i) x[i] = {prefix}_solver.solution->x[i];
  for (i = 0; i < {prefix.upper()}_M; ++i) y[i] = {prefix}_solver.solution->y[i];
  *iter = {prefix}_solver.info->iter;
  *status = {prefix}_solver.info->status_val;
  return (int)flag;
}}
"""


def _osqp_cmake(prefix: str) -> str:
    return f"""# Embedded OSQP solver {prefix} (OSQP codegen, vector updates) with the ehas driver.
cmake_minimum_required(VERSION 3.10)
project({prefix}_osqp C)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
file(GLOB OSQP_SOURCES ${{CMAKE_CURRENT_SOURCE_DIR}}/src/*.c)
add_library({prefix} SHARED ${{OSQP_SOURCES}} {prefix}_workspace.c {prefix}_driver.c)
set_target_properties({prefix} PROPERTIES POSITION_INDEPENDENT_CODE ON
  LIBRARY_OUTPUT_DIRECTORY ${{CMAKE_CURRENT_SOURCE_DIR}})
target_include_directories({prefix} PRIVATE
  ${{CMAKE_CURRENT_SOURCE_DIR}}/inc/public ${{CMAKE_CURRENT_SOURCE_DIR}}/inc/private
  ${{CMAKE_CURRENT_SOURCE_DIR}})
target_link_libraries({prefix} m)
"""


def export_osqp(
    problem_data: dict[str, Any],
    settings: dict[str, Any],
    out_dir: str | os.PathLike[str],
    *,
    prefix: str = "ehas_mpc",
) -> OSQPExport:
    """Generate embedded C code of an OSQP problem with OSQP 1.x's codegen.

    The generated solver (``parameters='vectors'``: ``q``, ``l`` and ``u`` may change at
    run time, ``P`` and ``A`` are fixed) gets a flat C driver ``PREFIX_solve`` and a
    ``CMakeLists.txt`` building ``libPREFIX.so``. OSQP's Python wrapper is not used: its
    build downloads pybind11 at configure time.

    Parameters
    ----------
    problem_data : dict
        ``P`` (n x n, only its upper triangle is used), ``q`` (n), ``A`` (m x n), ``l``,
        ``u`` (m; ``+-inf`` allowed), as scipy sparse matrices or arrays.
    settings : dict
        OSQP settings (``eps_abs``, ``max_iter``, ...). ``adaptive_rho`` must be False
        (forced), ``verbose`` is forced False.
    out_dir : path-like
        Folder to write.
    prefix : str
        C identifier prefixing files and symbols.
    """
    _check_identifier("prefix", prefix)
    problem = _check_problem(problem_data)
    s = _osqp_settings(settings)
    solver = _new_solver(problem, s)
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    try:
        solver.codegen(str(out), parameters="vectors", extension_name=None,
                       force_rewrite=True, prefix=f"{prefix}_")
    except (AssertionError, RuntimeError, OSError) as exc:
        raise CodegenError(f"OSQP codegen into '{out}' failed: {exc}") from exc
    n, m = problem["A"].shape[1], problem["A"].shape[0]
    (out / f"{prefix}_driver.c").write_text(_driver_c(prefix, n, m))
    (out / "CMakeLists.txt").write_text(_osqp_cmake(prefix))
    return OSQPExport(prefix=prefix, out_dir=out, n=n, m=m, settings=s, problem=problem,
                      library=out / f"lib{prefix}.so")


def compile_osqp(export: OSQPExport, *, cc: str | None = None) -> Path:
    """Build the embedded solver with CMake into ``libPREFIX.so``.

    Parameters
    ----------
    export : OSQPExport
    cc : str, optional
        C compiler (default ``CC`` or ``gcc``).

    Raises
    ------
    CodegenError
        cmake or the compiler is missing or fails; the message has their output.
    """
    cmake = _resolve_tool("cmake", "build tool", "install cmake")
    compiler = _resolve_tool(cc or _default_compiler(), "C compiler", "set CC or install gcc")
    build = export.out_dir / "build"
    _run([*cmake, "-S", str(export.out_dir), "-B", str(build),
          f"-DCMAKE_C_COMPILER={shutil.which(compiler[0])}", "-DCMAKE_BUILD_TYPE=Release"],
         export.out_dir, "cmake configure")
    _run([*cmake, "--build", str(build), "--", "-j2"], export.out_dir, "cmake build")
    if not export.library.exists():
        raise CodegenError(f"cmake build did not produce '{export.library}'")
    alloc = [s for s in undefined_symbols(export.library) if s in _ALLOC_SYMBOLS]
    if alloc:
        raise CodegenError(
            f"embedded OSQP library '{export.library}' links {alloc}; expected no dynamic "
            "allocation in embedded mode"
        )
    return export.library


_ALLOC_SYMBOLS = frozenset({"malloc", "calloc", "realloc", "free", "aligned_alloc"})


def undefined_symbols(library: str | os.PathLike[str]) -> list[str]:
    """Names of the undefined (imported) symbols of a shared library, via ``nm -D``.

    Version suffixes (``sin@GLIBC_2.2.5``) are stripped. Used to check that a build
    imports nothing but libc/libm maths and no allocator.

    Raises
    ------
    CodegenError
        ``nm`` is not installed or fails.
    """
    nm = _resolve_tool("nm", "symbol lister", "install binutils")
    proc = _run([*nm, "-D", "--undefined-only", str(library)], Path(library).parent, "nm")
    names = []
    for line in proc.stdout.splitlines():
        parts = line.split()
        if parts:
            names.append(parts[-1].split("@")[0])
    return names


class CompiledOSQP:
    """The embedded OSQP solver loaded through ``ctypes``; state persists across solves
    (warm start), exactly like the solver on the ECU."""

    def __init__(self, export: OSQPExport) -> None:
        self.export = export
        p = export.prefix
        self._lib = _open_library(export.library)
        for sym in ("n", "m", "float_size", "int_size"):
            _symbol(self._lib, f"{p}_{sym}", export.library).restype = ctypes.c_int
        self.n = int(getattr(self._lib, f"{p}_n")())
        self.m = int(getattr(self._lib, f"{p}_m")())
        fsize = int(getattr(self._lib, f"{p}_float_size")())
        isize = int(getattr(self._lib, f"{p}_int_size")())
        if fsize != 8:
            raise CodegenError(f"embedded OSQP uses {fsize}-byte floats; expected double")
        self._int = ctypes.c_longlong if isize == 8 else ctypes.c_int
        self._solve = _symbol(self._lib, f"{p}_solve", export.library)
        self._solve.restype = ctypes.c_int
        self._cold = _symbol(self._lib, f"{p}_cold_start", export.library)
        self._cold.restype = None

    def cold_start(self) -> None:
        """Reset the iterates to zero, the state of a freshly set-up solver."""
        self._cold()

    def solve(self, q: np.ndarray, lo: np.ndarray, up: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, int, int]:
        """Update the vectors and solve; return ``(x, y, iterations, status_val)``."""
        dp = ctypes.POINTER(ctypes.c_double)
        # OSQP stores infinite bounds as +-OSQP_INFTY (1e30) after setup; do the same.
        vecs = [np.ascontiguousarray(np.clip(np.asarray(v, dtype=float), -1e30, 1e30))
                for v in (q, lo, up)]
        x, y = np.zeros(self.n), np.zeros(self.m)
        it, st = self._int(0), self._int(0)
        flag = self._solve(*[v.ctypes.data_as(dp) for v in vecs], x.ctypes.data_as(dp),
                           y.ctypes.data_as(dp), ctypes.byref(it), ctypes.byref(st))
        if flag != 0:
            raise CodegenError(f"embedded OSQP returned error flag {flag}")
        return x, y, int(it.value), int(st.value)


def load_osqp(export: OSQPExport) -> CompiledOSQP:
    """Load a built embedded solver; see :class:`CompiledOSQP`."""
    return CompiledOSQP(export)


@dataclass(frozen=True)
class OSQPVerificationReport:
    """Result of :func:`verify_osqp`."""

    n_samples: int
    """Number of random vector sets solved."""
    max_x_error: float
    """max |x_embedded - x_python| / max(1, |x_python|_inf) over samples."""
    max_y_error: float
    """The same for the dual y."""
    iterations_equal: bool
    """Whether both solvers took the same number of ADMM iterations every time."""
    all_solved: bool
    """Whether every solve returned status 'solved' in both."""
    tol: float
    """Tolerance used on the scaled errors."""
    passed: bool
    """Whether every figure is within tolerance."""


def verify_osqp(
    export: OSQPExport,
    *,
    n: int = 50,
    seed: int = 0,
    sigma: float = 0.1,
    tol: float = 1e-9,
    raise_on_fail: bool = True,
) -> OSQPVerificationReport:
    """Compare the embedded solver with Python OSQP at random ``q``, ``l``, ``u``.

    Both solvers are set up with the same data and settings (``adaptive_rho`` False), the
    embedded one is cold-started, and both see the same sequence of updates, so they run
    the same ADMM iterations with the same warm starts. Each sample shifts ``q`` by
    Gaussian noise of standard deviation ``sigma * max(1, |q|_inf)`` and shifts ``l`` and
    ``u`` together by one draw scaled by ``max(1, |finite bounds|_inf)`` (widths,
    equality rows and infinite bounds kept).

    The default ``tol = 1e-9`` on ``|x_c - x_py|_inf / max(1, |x_py|_inf)`` (and the same
    for ``y``): the two builds execute the same C code compiled twice, so they can differ
    only by round-off (measured: bit-identical on x86-64 gcc). ADMM is non-expansive, so
    round-off does not grow beyond roughly ``k * eps * cond(KKT)`` over ``k`` iterations.
    1e-9 is far below the accuracy ``eps_abs`` of 1e-3..1e-6 used in practice, so an
    embedded solver that stops at another iterate, or solves another problem, fails.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError(f"n = {n!r} is not allowed; expected an integer >= 1")
    for qname, val in (("sigma", sigma), ("tol", tol)):
        if not (isinstance(val, int | float) and math.isfinite(val) and val > 0):
            raise ParameterError(f"{qname} = {val!r} is not allowed; expected a number > 0")
    compiled = load_osqp(export)
    compiled.cold_start()  # the library is shared per process: start like a fresh setup
    ref = _new_solver(export.problem, export.settings)
    q0, l0, u0 = export.problem["q"], export.problem["l"], export.problem["u"]
    qs = sigma * max(1.0, float(np.max(np.abs(q0), initial=0.0)))
    fin = np.concatenate([l0[np.isfinite(l0)], u0[np.isfinite(u0)]])
    bs = sigma * max(1.0, float(np.max(np.abs(fin), initial=0.0)))
    rng = np.random.default_rng(seed)
    ex = ey = 0.0
    same_iter = solved = True
    for _ in range(n):
        q = q0 + qs * rng.standard_normal(q0.size)
        shift = bs * rng.standard_normal(l0.size)
        lo, up = l0 + shift, u0 + shift
        ref.update(q=q, l=lo, u=up)
        r = ref.solve(raise_error=False)
        x, y, it, st = compiled.solve(q, lo, up)
        ex = max(ex, float(np.max(np.abs(x - r.x), initial=0.0)
                           / max(1.0, float(np.max(np.abs(r.x), initial=0.0)))))
        ey = max(ey, float(np.max(np.abs(y - r.y), initial=0.0)
                           / max(1.0, float(np.max(np.abs(r.y), initial=0.0)))))
        same_iter &= it == int(r.info.iter)
        solved &= st == 1 and int(r.info.status_val) == 1
    passed = ex <= tol and ey <= tol and solved
    report = OSQPVerificationReport(n_samples=n, max_x_error=ex, max_y_error=ey,
                                    iterations_equal=same_iter, all_solved=solved, tol=tol,
                                    passed=passed)
    if raise_on_fail and not passed:
        raise CodegenError(
            f"embedded OSQP '{export.prefix}' disagrees with Python OSQP over {n} samples: "
            f"x error {ex:.3e}, y error {ey:.3e} (tol {tol:.1e}), all solved {solved}, "
            f"same iterations {same_iter}"
        )
    return report

