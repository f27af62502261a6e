"""Export of a CasADi control law (or an exportable Block) as a self-contained C99 folder.

:func:`export_c` writes, into a safe export folder (:mod:`.folders`):

- ``NAME.c`` / ``NAME.h``: CasADi ``CodeGenerator`` output (common-subexpression
  elimination, no dynamic allocation, no run-time dependence on CasADi), made free of
  warnings under ``-std=c99 -Wall -Wextra -pedantic`` (unused parameters are cast to void);
- ``main.c``: an example program that replays recorded inputs from a CSV file;
- ``Makefile`` and ``CMakeLists.txt`` building ``main`` and ``libNAME.so``;
- with example inputs: ``example_inputs.csv``, ``expected_outputs.csv`` (the Python twin's
  outputs at those inputs), ``check.c`` and a ``make check`` target comparing the two;
- with an initial law state: ``initial_state.csv`` (index, name, initial value);
- ``README.md`` documenting the files, the signature, the order and units of every signal,
  the initial state, the work-array sizes and the check tolerance.

Every text file comes from a template in ``templates/`` (:class:`string.Template`).
"""

from __future__ import annotations

import os
import re
import shlex
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ehas.design.codegen._common import (
    check_identifier,
    csv_text,
    default_compiler,
    render,
)
from ehas.design.codegen.folders import prepare_export_dir, write_file
from ehas.design.codegen.verify import DOUBLE_RTOL, float_rtol
from ehas.errors import CodegenError, ParameterError
from ehas.solvers.block import Block, Signal

__all__ = ["ExportSettings", "SignalDoc", "ExportResult", "export_c", "law_function",
           "silence_unused_parameters"]

_ALLOC = re.compile(r"\b(malloc|calloc|realloc|free|alloca)\s*\(")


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

    compiler: str = field(default_factory=default_compiler)
    """C compiler command; defaults to the environment variable ``CC`` or ``"gcc"``. May
    carry words, e.g. ``"gcc -m64"``."""

    cflags: tuple[str, ...] = ("-O2", "-std=c99", "-Wall", "-Wextra", "-pedantic")
    """Compiler flags. The generated law and driver compile without a warning under
    ``-std=c99 -Wall -Wextra -pedantic`` (add ``-Werror`` to make sure). Do not add
    ``-ffast-math``: it reorders floating-point operations and breaks the stated
    verification tolerance."""

    def __post_init__(self) -> None:
        if self.name is not None:
            check_identifier("ExportSettings.name", self.name)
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
    """``Makefile`` building ``main`` and ``libNAME.so`` (and ``make check``)."""
    cmakelists: Path
    """``CMakeLists.txt`` building the same two targets."""
    readme: Path
    """``README.md`` with signature, order, units and work sizes."""
    example_csv: Path | None
    """``example_inputs.csv`` when example inputs were given."""
    expected_csv: Path | None
    """``expected_outputs.csv`` (the Python twin's outputs at the example inputs) when
    example inputs were given."""
    initial_state_csv: Path | None
    """``initial_state.csv`` (index, name, initial value of each law state) when an initial
    state was given (or came from a Block)."""
    check_rtol: float
    """Relative tolerance of ``make check``: :data:`~.verify.DOUBLE_RTOL` for double builds,
    :func:`~.verify.float_rtol` of the law for float builds."""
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
    """The Function that was exported (renamed, dense, CSE applied)."""
    reference: ca.Function = field(repr=False)
    """The law as given (or the Block's step function), before renaming, densifying and
    CSE: an independent Python twin, evaluated by CasADi's virtual machine."""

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


_DEFINITION = re.compile(
    r"^(?:CASADI_SYMBOL_EXPORT\s+)?(?:static\s+)?(?:const\s+)?[A-Za-z_][\w \t\*]*?"
    r"\b(?P<fname>[A-Za-z_]\w*)\((?P<params>[^()]*)\)\s*\{\s*$"
)
_NOT_FUNCTIONS = frozenset({"if", "for", "while", "switch", "return", "sizeof"})


def silence_unused_parameters(source: str) -> str:
    """Cast every parameter of every function definition to ``void`` at its top.

    CasADi's generated functions keep a fixed signature (``arg, res, iw, w, mem``) whether
    they use every argument or not, which ``-Wextra`` reports as unused parameters (and
    ``-Werror`` turns into errors). A ``(void)name;`` statement uses the parameter without
    changing what the function computes. Only definitions that start at column 0 and end
    their line with ``{`` are touched (CasADi's layout).
    """
    out: list[str] = []
    for line in source.splitlines(keepends=True):
        out.append(line)
        found = _DEFINITION.match(line)
        if not found or found.group("fname") in _NOT_FUNCTIONS:
            continue
        names = []
        for param in found.group("params").split(","):
            words = re.findall(r"[A-Za-z_]\w*", param)
            if words and words != ["void"]:
                names.append(words[-1])
        if names:
            out.append("  " + " ".join(f"(void){n};" for n in names) + "\n")
    return "".join(out)


def law_function(law: Any) -> tuple[ca.Function, np.ndarray | None,
                                    list[SignalDoc] | None, list[SignalDoc] | None]:
    """The CasADi Function of a law, with its initial state and signal docs if known.

    A :class:`casadi.Function` is returned as is (no initial state, no docs). A Block
    (:mod:`ehas.solvers.block`) gives ``step_function()`` ``(x, u_1, ..) -> (x_next, y_1,
    ..)``, its ``initial_state()`` and docs built from its input and output signals.

    Raises
    ------
    CodegenError
        The Block is not exportable (a Python block: no CasADi step function).
    ParameterError
        Anything else.
    """
    if isinstance(law, ca.Function):
        return law, None, None, None
    if isinstance(law, Block):
        name = law.name
        if not law.exportable:
            raise CodegenError(
                f"block {name!r} ({type(law).__name__}) is not exportable: it steps in "
                "Python (e.g. a QP solve), so it has no CasADi step function to generate C "
                "from; export a CasADi block, or export_daqp for a QP-MPC's QP route")
        function = law.step_function()
        n_states = int(law.n_states)
        x0 = np.asarray(law.initial_state(), dtype=float).reshape(-1)
        state = ([SignalDoc("state", n_states, "-", f"state of block {name}")]
                 if n_states else [])
        nxt = ([SignalDoc("state_next", n_states, "-", f"next state of block {name}")]
               if n_states else [])
        return (function, x0, state + _signal_docs(law.inputs),
                nxt + _signal_docs(law.outputs))
    raise ParameterError(
        f"law = {type(law).__name__} is not allowed; expected a casadi.Function or an "
        "exportable Block (ehas.solvers.block)")


def _signal_docs(signals: Sequence[Signal]) -> list[SignalDoc]:
    docs: list[SignalDoc] = []
    for sig in signals:
        size = int(sig.size)
        if size == 0:
            continue
        labels, units = sig.labels, sig.units
        if units is None and labels is None:
            docs.append(SignalDoc(sig.name, size, sig.unit, sig.name))
            continue
        for k in range(size):
            label = labels[k] if labels is not None else f"{sig.name}[{k}]"
            unit = units[k] if units is not None else sig.unit
            docs.append(SignalDoc(f"{sig.name}.{label}", 1, unit, f"{sig.name} element {k}"))
    return docs


def _table(pairs: list[tuple[int, SignalDoc]], names: Sequence[str], kind: str) -> str:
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


def _check_state(initial_state: Any, state_names: Any, n_state: int,
                 default_names: list[str]) -> tuple[np.ndarray | None, list[str]]:
    if initial_state is None:
        if state_names is not None:
            raise ParameterError("state_names was given without initial_state")
        return None, default_names
    x0 = np.asarray(initial_state, dtype=float).reshape(-1)
    if x0.size != n_state:
        raise ParameterError(f"initial_state has {x0.size} elements; input 0 of the law "
                             f"(its state) has {n_state}")
    if not np.all(np.isfinite(x0)):
        raise ParameterError("initial_state contains NaN or inf; only finite values")
    names = default_names if state_names is None else [str(n) for n in state_names]
    if len(names) != n_state or any(not n or re.search(r"[,\"\n\r|]", n) for n in names):
        raise ParameterError(f"state_names must be {n_state} non-empty names without commas, "
                             "quotes, '|' or newlines")
    return x0, names


def _reference_outputs(reference: ca.Function, rows: np.ndarray, sizes: list[int],
                       precision: str) -> np.ndarray:
    """The Python twin (CasADi's VM) at each example row, outputs concatenated."""
    bounds = np.cumsum([0, *sizes])
    out = []
    for row in rows:
        x = row.astype(np.float32).astype(np.float64) if precision == "float" else row
        args = [ca.DM(np.reshape(x[bounds[i]:bounds[i + 1]], reference.size_in(i),
                                 order="F")) for i in range(reference.n_in())]
        res = reference.call(args)
        out.append(np.concatenate([np.asarray(ca.densify(r).full(), float).ravel(order="F")
                                   for r in res]) if res else np.zeros(0))
    values = np.array(out, dtype=float).reshape(len(rows), -1)
    if not np.all(np.isfinite(values)):
        raise ParameterError("the law is not finite at some example input; give example "
                             "inputs inside its domain")
    return values


def _column_atols(expected: np.ndarray, sizes: list[int], rtol: float) -> list[float]:
    """atol per output column: rtol times the scale (max |value|) of its output signal."""
    atols: list[float] = []
    start = 0
    for size in sizes:
        block = expected[:, start:start + size]
        scale = float(np.max(np.abs(block))) if block.size else 0.0
        atols.extend([rtol * scale if scale > 0 else rtol] * size)
        start += size
    return atols


def _c_list(values: Sequence[object], per_line: int = 0) -> str:
    """Values of a C array initialiser (``0`` for none), ``per_line`` to a line if > 0."""
    if not values:
        return "0"
    text = [str(v) for v in values]
    if per_line <= 0:
        return ", ".join(text)
    rows = [", ".join(text[k:k + per_line]) for k in range(0, len(text), per_line)]
    return "\n    " + ",\n    ".join(rows) + "\n"


def export_c(
    law: Any,
    out_dir: str | os.PathLike[str],
    *,
    settings: ExportSettings | None = None,
    inputs: Sequence[SignalDoc] | None = None,
    outputs: Sequence[SignalDoc] | None = None,
    example_inputs_csv: np.ndarray | None = None,
    initial_state: np.ndarray | None = None,
    state_names: Sequence[str] | None = None,
    force: bool = False,
) -> ExportResult:
    """Write a self-contained C99 export of a CasADi law or an exportable Block.

    Parameters
    ----------
    law : casadi.Function or Block
        The law: any Function with numeric inputs and outputs (sparse signals are exported
        dense, structural zeros become explicit zeros), by convention ``(law_state, ...)
        -> (law_state_next, ...)``; or a Block, whose ``step_function()`` is exported
        (a Python block raises :class:`CodegenError`).
    out_dir : path-like
        Folder to write: new, empty, or one an earlier export created (rules in
        :mod:`ehas.design.codegen.folders`). ``""``, ``/`` and the repository root are
        refused.
    settings : ExportSettings, optional
        Name, precision, CSE, compiler and flags (defaults: ``ExportSettings()``).
    inputs, outputs : sequence of SignalDoc, optional
        Documentation tiling the inputs / outputs in order (name, size, SI unit,
        description). ``None`` documents each signal by its CasADi name, unit ``"-"``
        (a Block documents its own signals).
    example_inputs_csv : numpy.ndarray, optional
        ``(n_calls, n_inputs_total)`` inputs written as ``example_inputs.csv`` for
        ``main``; with them come ``expected_outputs.csv`` and ``make check``.
    initial_state : numpy.ndarray, optional
        Initial value of input 0 (the law state), documented in the README and written
        as ``initial_state.csv``. A Block gives its own.
    state_names : sequence of str, optional
        Name of each law state element (default: the CSV column names of input 0).
    force : bool
        Write into an existing non-empty folder that the export did not create.

    Returns
    -------
    ExportResult
        Paths, size of ``NAME.c`` in bytes, number of instructions and work sizes.

    Raises
    ------
    ParameterError
        Bad settings, documentation that does not tile the signals, bad example inputs or
        initial state, an export folder the rules refuse.
    CodegenError
        CasADi cannot generate the law, the generated code allocates memory, or the law
        is a Block that cannot be exported.
    """
    settings = ExportSettings() if settings is None else settings
    if not isinstance(settings, ExportSettings):
        raise ParameterError(f"settings = {settings!r} must be an ExportSettings")
    function, block_x0, block_in, block_out = law_function(law)
    inputs = block_in if inputs is None else inputs
    outputs = block_out if outputs is None else outputs
    initial_state = block_x0 if initial_state is None else initial_state
    name = settings.name or function.name()
    check_identifier("law name (ExportSettings.name or Function name)", name)
    try:
        prepared = _prepare_function(function, name, settings.cse)
    except RuntimeError as exc:
        raise CodegenError(f"cannot prepare Function '{function.name()}' for export: {exc}") \
            from exc
    in_names = [prepared.name_in(i) for i in range(prepared.n_in())]
    out_names = [prepared.name_out(i) for i in range(prepared.n_out())]
    in_sizes = [prepared.numel_in(i) for i in range(prepared.n_in())]
    out_sizes = [prepared.numel_out(i) for i in range(prepared.n_out())]
    in_pairs = _tile_docs(inputs, in_names, in_sizes, "input")
    out_pairs = _tile_docs(outputs, out_names, out_sizes, "output")
    in_cols, out_cols = _columns(in_pairs), _columns(out_pairs)
    if len(set(in_cols)) != len(in_cols) or len(set(out_cols)) != len(out_cols):
        raise ParameterError(
            "signal documentation gives duplicate CSV column names; use distinct "
            f"SignalDoc names (inputs {in_cols}, outputs {out_cols})"
        )
    n_state = in_sizes[0] if in_sizes else 0
    x0, names0 = _check_state(initial_state, state_names, n_state, in_cols[:n_state])
    example = None
    if example_inputs_csv is not None:
        example = np.asarray(example_inputs_csv, dtype=float)
        if example.ndim == 1:
            example = example.reshape(1, -1)
        if example.ndim != 2 or example.shape[1] != sum(in_sizes) or example.shape[0] < 1:
            raise ParameterError(
                f"example_inputs_csv has shape {np.shape(example_inputs_csv)}; expected "
                f"(n_calls >= 1, {sum(in_sizes)})"
            )
        if not np.all(np.isfinite(example)):
            raise ParameterError("example_inputs_csv contains NaN or inf; only finite values")
    rtol = DOUBLE_RTOL if settings.precision == "double" else float_rtol(prepared)
    expected = (None if example is None else
                _reference_outputs(function, example, in_sizes, settings.precision))

    source, header = _generate(prepared, name, settings)
    work = {}
    for key in ("ARG", "RES", "IW", "W"):
        found = re.search(rf"#define {name}_SZ_{key} (\d+)", header)
        if not found:
            raise CodegenError(f"generated header '{name}.h' lacks {name}_SZ_{key}")
        work[key] = int(found.group(1))

    out = prepare_export_dir(out_dir, force=force)
    c_file = write_file(out, f"{name}.c", source)
    h_file = write_file(out, f"{name}.h", header)
    fmt = "%.17g" if settings.precision == "double" else "%.9g"
    line_len = 64 * (sum(in_sizes) + 1) + sum(len(c) + 1 for c in in_cols) + 256
    in_off = np.concatenate(([0], np.cumsum(in_sizes)[:-1])).astype(int).tolist()
    out_off = np.concatenate(([0], np.cumsum(out_sizes)[:-1])).astype(int).tolist()
    main_file = write_file(out, "main.c", render(
        "main.c", name=name, fmt=fmt, n_in=len(in_sizes), n_out=len(out_sizes),
        n_in_total=sum(in_sizes), n_out_total=sum(out_sizes), line_len=line_len,
        n_in_array=max(len(in_off), 1), n_out_array=max(len(out_off), 1),
        in_offsets=_c_list(in_off), out_offsets=_c_list(out_off), header=",".join(out_cols)))
    example_csv = expected_csv = check_file = None
    if example is not None and expected is not None:
        example_csv = write_file(out, "example_inputs.csv", csv_text(in_cols, example))
        expected_csv = write_file(out, "expected_outputs.csv", csv_text(out_cols, expected))
        check_file = write_file(out, "check.c", render(
            "check.c", n_cols=len(out_cols), rtol=repr(rtol),
            rtol_reason=_rtol_reason(settings.precision),
            line_len=64 * (len(out_cols) + 1) + sum(len(c) + 1 for c in out_cols) + 256,
            atols=_c_list([repr(a) for a in _column_atols(expected, out_sizes, rtol)], 4)))
    initial_csv = None
    if x0 is not None and x0.size:
        lines = ["index,name,initial_value"]
        lines += [f"{k},{n},{float(v)!r}" for k, (n, v) in enumerate(zip(names0, x0,
                                                                         strict=True))]
        initial_csv = write_file(out, "initial_state.csv", "\n".join(lines) + "\n")
    # a re-export into its own folder leaves no file of an earlier export behind that
    # this one does not write (a stale expected_outputs.csv would check the wrong law)
    written = {p.name for p in (example_csv, expected_csv, check_file, initial_csv) if p}
    for stale in ("example_inputs.csv", "expected_outputs.csv", "check.c",
                  "initial_state.csv", "outputs.csv", "check_outputs", "run_inputs.csv"):
        if stale not in written and (out / stale).is_file():
            (out / stale).unlink()
    makefile = write_file(out, "Makefile", render(
        "Makefile", name=name, compiler=settings.compiler,
        cflags=" ".join(shlex.quote(f) for f in settings.cflags),
        check_rules=_check_rules(example_csv is not None)))
    cmakelists = write_file(out, "CMakeLists.txt", render("CMakeLists.txt", name=name))

    result = ExportResult(
        name=name, out_dir=out, c_file=c_file, h_file=h_file, main_file=main_file,
        makefile=makefile, cmakelists=cmakelists, readme=out / "README.md",
        example_csv=example_csv, expected_csv=expected_csv, initial_state_csv=initial_csv,
        check_rtol=float(rtol), library=out / f"lib{name}.so", example_binary=out / "main",
        c_size_bytes=c_file.stat().st_size, n_instructions=int(prepared.n_instructions()),
        sz_arg=work["ARG"], sz_res=work["RES"], sz_iw=work["IW"], sz_w=work["W"],
        function_work=(int(prepared.sz_arg()), int(prepared.sz_res()),
                       int(prepared.sz_iw()), int(prepared.sz_w())),
        input_names=tuple(in_names), output_names=tuple(out_names),
        input_shapes=tuple(prepared.size_in(i) for i in range(prepared.n_in())),
        output_shapes=tuple(prepared.size_out(i) for i in range(prepared.n_out())),
        input_columns=tuple(in_cols), output_columns=tuple(out_cols),
        settings=settings, function=prepared, reference=function,
    )
    write_file(out, "README.md", _readme(result, in_pairs, out_pairs, x0, names0,
                                         example, check_file is not None))
    return result


def _generate(law: ca.Function, name: str, settings: ExportSettings) -> tuple[str, str]:
    """CasADi's C code and header of the law, post-processed; nothing written to out."""
    opts = {
        "with_header": True,
        "with_mem": False,
        "main": False,
        "mex": False,
        "casadi_real": settings.precision,
        "casadi_int": settings.int_type,
    }
    with tempfile.TemporaryDirectory(prefix="ehas-export-") as tmp:
        try:
            cg = ca.CodeGenerator(f"{name}.c", opts)
            cg.add(law)
            cg.generate(tmp + os.sep)
        except RuntimeError as exc:
            raise CodegenError(f"CasADi could not generate C code for '{name}': {exc}") \
                from exc
        source = (Path(tmp) / f"{name}.c").read_text()
        header = (Path(tmp) / f"{name}.h").read_text()
    if settings.precision == "float":
        source = source.replace(
            "#include <math.h>\n",
            "#include <math.h>\n/* float build: type-generic maths, sin -> sinf, ... */\n"
            "#include <tgmath.h>\n",
            1,
        )
    source = silence_unused_parameters(source)
    hit = _ALLOC.search(source)
    if hit:
        raise CodegenError(
            f"generated code for '{name}' calls {hit.group(1)}(); an ECU export must not "
            "allocate memory (remove external or solver calls from the law)"
        )
    if "#include <casadi" in source:
        raise CodegenError(f"generated code for '{name}' includes CasADi headers")
    return source, header


def _rtol_reason(precision: str) -> str:
    if precision == "double":
        return ("the verification tolerance of double builds: the C code performs CasADi's "
                "operations in the same order")
    return ("float_rtol = 4 N 2^-24 for the N instructions of the law; the expected outputs "
            "were evaluated at the inputs rounded to float")


def _check_rules(with_example: bool) -> str:
    if not with_example:
        return ("check:\n\t@echo 'this export has no example inputs: export with "
                "example_inputs_csv to get make check' >&2; exit 1\n")
    return ("check_outputs: check.c\n\t$(CC) $(CFLAGS) -o $@ check.c $(LDLIBS)\n\n"
            "check: main check_outputs example_inputs.csv expected_outputs.csv\n"
            "\t./main example_inputs.csv outputs.csv\n"
            "\t./check_outputs expected_outputs.csv outputs.csv\n")


def _readme(res: ExportResult, in_pairs: list[tuple[int, SignalDoc]],
            out_pairs: list[tuple[int, SignalDoc]], x0: np.ndarray | None,
            state_names: list[str], example: np.ndarray | None, with_check: bool) -> str:
    n = res.name
    files = [(f"{n}.c", "the law (CasADi generated C99)"),
             (f"{n}.h", "its header: prototypes and work-array sizes"),
             ("main.c", "example program: replays a CSV of inputs, prints the outputs"),
             ("Makefile", "`make` builds `main` and `lib" + n + ".so`"
              + ("; `make check` compares with `expected_outputs.csv`" if with_check else "")),
             ("CMakeLists.txt", "the same build with CMake"),
             ("README.md", "this file")]
    if with_check and example is not None:
        files += [("example_inputs.csv", f"{len(example)} example input rows for `main`"),
                  ("expected_outputs.csv", "the Python twin's outputs at those rows"),
                  ("check.c", "comparison program of `make check` (`check_outputs`)")]
    if res.initial_state_csv is not None:
        files.append(("initial_state.csv", "initial value of every law state"))
    files_table = "\n".join(f"| `{f}` | {what} |" for f, what in files)
    sig_in = ", ".join(f"{nm}[{r}x{c}]" for nm, (r, c) in
                       zip(res.input_names, res.input_shapes, strict=True))
    sig_out = ", ".join(f"{nm}[{r}x{c}]" for nm, (r, c) in
                        zip(res.output_names, res.output_shapes, strict=True))
    n_state = res.input_shapes[0][0] * res.input_shapes[0][1] if res.input_shapes else 0
    if n_state == 0:
        state_section = "This law has no state: every call depends only on its inputs."
    elif x0 is None:
        state_section = (
            "No initial law state was given at export. If input `arg[0]` "
            f"({res.input_names[0]}, {n_state} elements) is the law state (the convention "
            "`(law_state, ...) -> (law_state_next, ...)`), start it from the value your "
            "design prescribes and copy `res[0]` into `arg[0]` after every call.")
    else:
        rows = ["| index | name | initial value |", "|---|---|---|"]
        rows += [f"| {k} | {nm} | {float(v)!r} |" for k, (nm, v)
                 in enumerate(zip(state_names, x0, strict=True))]
        state_section = (
            f"Input `arg[0]` ({res.input_names[0]}, {n_state} elements) is the law state and "
            f"output `res[0]` ({res.output_names[0]}) its next value. Before the first call "
            "set it to the values below (also in `initial_state.csv`, columns `index, name, "
            "initial_value`); after every call copy `res[0]` into `arg[0]` for the next "
            "sample period.\n\n" + "\n".join(rows))
    if with_check and example is not None:
        check_section = (
            "```\nmake check\n```\n\n"
            f"builds `main` and `check_outputs`, replays `example_inputs.csv` ({len(example)} "
            "rows, each an independent call) into `outputs.csv` and compares it with "
            "`expected_outputs.csv`: the outputs of the Python twin (the law as exported "
            "from Python, evaluated by CasADi's virtual machine) at the same inputs"
            + (", rounded to float" if res.settings.precision == "float" else "")
            + ". An element passes when |got − expected| ≤ atol + rtol·|expected| with "
            f"rtol = {res.check_rtol:.3g} ({_rtol_reason(res.settings.precision)}) and atol "
            "= rtol × the largest |expected| of its output signal. It prints the worst "
            "error as a fraction of the allowed one and exits 0 on PASS, 3 on FAIL.")
    else:
        check_section = ("This export has no example inputs, so `make check` has nothing to "
                         "compare; export with example inputs to get it.")
    run_line = ("./main example_inputs.csv [outputs.csv]" if example is not None
                else "./main your_inputs.csv [outputs.csv]")
    return render(
        "README.md", name=n, casadi_version=ca.__version__,
        tgmath_note=" and `<tgmath.h>`" if res.settings.precision == "float" else "",
        files_table=files_table, signature_in=sig_in, signature_out=sig_out,
        precision=res.settings.precision, int_type=res.settings.int_type,
        n_instructions=res.n_instructions, c_size_bytes=res.c_size_bytes,
        inputs_table=_table(in_pairs, res.input_names, "arg"),
        outputs_table=_table(out_pairs, res.output_names, "res"),
        units_note="\nUnits are SI; `-` marks a dimensionless (e.g. normalised) quantity.\n",
        initial_state_section=state_section, sz_arg=res.sz_arg, sz_res=res.sz_res,
        sz_iw=res.sz_iw, sz_w=res.sz_w, function_work=", ".join(map(str, res.function_work)),
        compiler=res.settings.compiler, run_line=run_line,
        n_inputs_total=res.n_inputs_total, output_header=",".join(res.output_columns),
        check_section=check_section, state_usage="")
