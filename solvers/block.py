"""One contract for every sampled piece: the :class:`Block`, and its composition.

A block is one sampled system with named, unit-carrying ports::

    x_next = F(x, u_1, ..., u_k),   (y_1, ..., y_m) = H(x, u_1, ..., u_k)

evaluated once per ``sample_time`` [s].  Controllers, force loops, filters, observers and
the plant discretisation are blocks.  Two kinds exist:

- :class:`CasadiBlock`: F and H are one ``casadi.Function``
  ``(x, u_1, ..., u_k) -> (x_next, y_1, ..., y_m)`` whose input and output names are the
  signal names (``"x"`` and ``"x_next"`` for the state).  It is compiled into the
  simulator's loop, linearised by the mode analysis and exported to C.
- :class:`PythonBlock`: ``step`` is Python (an OSQP or DAQP solve, say); it runs from the
  simulator's Python loop and cannot be exported (``exportable = False``).

Composition
-----------
:func:`connect` (in the spirit of python-control's ``interconnect``) wires blocks by signal
name, or by explicit ``(source, destination)`` pairs written ``"block.signal"``;
:func:`series` and :func:`feedback` are special cases, :func:`fixed_input` feeds an input a
constant (a road-blind controller is ``fixed_input(controller, "road")``).  The state of a
composite is the concatenation of its parts' states, in the order the blocks are given.
Composing CasADi blocks gives a CasADi block whose function inlines the parts (SX when
every part is SX, so the composite evaluates exactly the operations of the parts);
composing any Python block gives a Python block.  Sizes and units are checked on every
connection.  An algebraic loop is allowed only through an output that does not depend on
the block's inputs (e.g. a plant discretisation whose output is its state); a Python block
declares that with ``feedthrough=False``.

Conventions of the simulator (:func:`ehas.solvers.integrate.simulate`)
---------------------------------------------------------------------
A *controller* has inputs ``"plant_state"`` and ``"road"`` (any order; a block that
ignores the road still declares it) and the output ``"command"``.  A Python controller may
declare a further input ``"road_ahead"``: the simulator passes it a function
``road_ahead(times) -> (len(times), n_road)`` of the road at times *relative to now* [s]
(a preview controller).  The full car's force laws have inputs ``"body_state"`` (14) and
``"road"`` (4) and the output ``"force"`` (4) [N].
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ehas.errors import CodegenError, ParameterError

__all__ = ["Signal", "Block", "CasadiBlock", "PythonBlock", "WrappedPythonBlock", "series",
           "feedback", "connect",
           "fixed_input", "static_block", "STATE_IN", "STATE_OUT"]

STATE_IN = "x"
"""Name of the state input of a block's step function."""
STATE_OUT = "x_next"
"""Name of the next-state output of a block's step function."""


@dataclass(frozen=True)
class Signal:
    """A named, unit-carrying port of a block.

    Attributes
    ----------
    name : str
        E.g. ``"plant_state"``, ``"road"``, ``"command"``, ``"force"``, ``"force_error"``.
    size : int
        Number of elements, >= 0.
    unit : str
        SI unit of every element (``"-"`` for a dimensionless one), or ``"mixed"`` with
        ``units`` given.
    units : tuple of str, optional
        Per-element SI units (required when ``unit == "mixed"``).
    labels : tuple of str, optional
        Per-element names (e.g. the state names).
    """

    name: str
    size: int
    unit: str
    units: tuple[str, ...] | None = None
    labels: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise ParameterError(f"Signal.name: got {self.name!r}; allowed: a Python "
                                 "identifier such as 'plant_state'")
        if isinstance(self.size, bool) or not isinstance(self.size, int | np.integer) \
                or self.size < 0:
            raise ParameterError(f"Signal {self.name!r}: size got {self.size!r}; allowed: an "
                                 "integer >= 0")
        object.__setattr__(self, "size", int(self.size))
        if not isinstance(self.unit, str) or not self.unit:
            raise ParameterError(f"Signal {self.name!r}: unit got {self.unit!r}; allowed: a "
                                 "non-empty SI unit string or 'mixed'")
        for field_name in ("units", "labels"):
            value = getattr(self, field_name)
            if value is None:
                continue
            value = tuple(str(v) for v in value)
            object.__setattr__(self, field_name, value)
            if len(value) != self.size:
                raise ParameterError(f"Signal {self.name!r}: {field_name} has {len(value)} "
                                     f"entries; allowed: size = {self.size}")
        if self.unit == "mixed" and self.units is None:
            raise ParameterError(f"Signal {self.name!r}: unit 'mixed' needs per-element units")

    def element_units(self) -> tuple[str, ...]:
        """The SI unit of every element."""
        return self.units if self.units is not None else (self.unit,) * self.size

    def renamed(self, name: str) -> Signal:
        """The same port under another name."""
        return Signal(name, self.size, self.unit, self.units, self.labels)


def _check_compatible(source: Signal, dest: Signal, where: str) -> None:
    if source.size != dest.size:
        raise ParameterError(f"{where}: signal {source.name!r} has size {source.size}, input "
                             f"{dest.name!r} needs {dest.size}; allowed: equal sizes")
    if source.size and source.element_units() != dest.element_units():
        raise ParameterError(f"{where}: signal {source.name!r} carries units "
                             f"{_unit_text(source)}, input {dest.name!r} expects "
                             f"{_unit_text(dest)}; allowed: equal units")


def _unit_text(signal: Signal) -> str:
    units = set(signal.element_units())
    return repr(signal.unit) if len(units) <= 1 else repr(signal.element_units())


def _sample_time(value: float | None, where: str) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{where}: sample_time got {value!r}; allowed: a number > 0 s "
                             "or None (a static block)") from exc
    if not (math.isfinite(v) and v > 0):
        raise ParameterError(f"{where}: sample_time got {value!r}; allowed: a number > 0 s "
                             "or None (a static block)")
    return v


class Block(ABC):
    """One sampled system ``x+ = F(x, u)``, ``y = H(x, u)`` (see the module docstring).

    Attributes
    ----------
    name : str
    sample_time : float or None
        [s]; None for a static block (no state), which takes the rate of what it is
        composed with.
    inputs, outputs : tuple of Signal
    n_states : int
    exportable : bool
        True when :meth:`step_function` exists (CasADi blocks).
    feedthrough : bool
        False when no output depends on the inputs (a Python block's declaration; a CasADi
        block's is computed per output).
    """

    name: str
    sample_time: float | None
    inputs: tuple[Signal, ...]
    outputs: tuple[Signal, ...]
    n_states: int
    exportable: bool = False
    feedthrough: bool = True

    def _init_ports(self, name: str, sample_time: float | None, inputs: Sequence[Signal],
                    outputs: Sequence[Signal], n_states: int) -> None:
        if not isinstance(name, str) or not name:
            raise ParameterError(f"Block.name: got {name!r}; allowed: a non-empty string")
        self.name = name
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)
        for ports, kind in ((self.inputs, "input"), (self.outputs, "output")):
            names = [s.name for s in ports]
            for s in ports:
                if not isinstance(s, Signal):
                    raise ParameterError(f"block {name!r}: {kind} {s!r} is not a Signal")
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise ParameterError(f"block {name!r}: {kind} names {dup} repeat; allowed: "
                                     "distinct names")
            if STATE_IN in names or STATE_OUT in names:
                raise ParameterError(f"block {name!r}: {kind} named {STATE_IN!r} or "
                                     f"{STATE_OUT!r} (reserved for the state)")
        self.n_states = int(n_states)
        self.sample_time = _sample_time(sample_time, f"block {name!r}")
        if self.sample_time is None and self.n_states:
            raise ParameterError(f"block {name!r}: a block with {self.n_states} states needs "
                                 "a sample_time > 0 s")

    # -- ports ------------------------------------------------------------------------------
    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.inputs)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.outputs)

    def input(self, name: str) -> Signal:
        """The input port called ``name``."""
        for s in self.inputs:
            if s.name == name:
                return s
        raise ParameterError(f"block {self.name!r} has no input {name!r}; its inputs: "
                             f"{', '.join(self.input_names) or '(none)'}")

    def output(self, name: str) -> Signal:
        """The output port called ``name``."""
        for s in self.outputs:
            if s.name == name:
                return s
        raise ParameterError(f"block {self.name!r} has no output {name!r}; its outputs: "
                             f"{', '.join(self.output_names) or '(none)'}")

    # -- behaviour --------------------------------------------------------------------------
    def initial_state(self) -> np.ndarray:
        """The state at the start of a run."""
        return np.zeros(self.n_states)

    def step_function(self) -> ca.Function:
        """``(x, u_1, ..., u_k) -> (x_next, y_1, ..., y_m)`` with the signal names.

        Raises
        ------
        CodegenError
            For a block that is not a CasADi function (it cannot be exported).
        """
        raise CodegenError(f"block {self.name!r} ({type(self).__name__}) is a Python block: "
                           "it has no CasADi step function and cannot be exported to C")

    def reset(self) -> None:
        """Clear internal (solver) state before a run; nothing for a CasADi block."""
        return None

    @abstractmethod
    def step(self, x: np.ndarray, *u: np.ndarray) -> tuple[np.ndarray, ...]:
        """One sample, numerically: ``(x_next, y_1, ..., y_m)``."""

    def evaluation_times(self) -> np.ndarray | None:
        """Wall times of the block's own evaluations [s], if it measures them (a Python
        block whose solver runs at a slower rate than it is called), else None."""
        return None

    def output_depends_on_inputs(self) -> tuple[bool, ...]:
        """Per output: True when it may depend on an input (direct feedthrough)."""
        return (self.feedthrough,) * len(self.outputs)

    def __repr__(self) -> str:
        ins = ", ".join(f"{s.name}({s.size})" for s in self.inputs)
        outs = ", ".join(f"{s.name}({s.size})" for s in self.outputs)
        return (f"{type(self).__name__}({self.name!r}, dt={self.sample_time}, "
                f"states={self.n_states}, ({ins}) -> ({outs}))")


class CasadiBlock(Block):
    """A block given by one ``casadi.Function`` ``(x, u_1..u_k) -> (x_next, y_1..y_m)``.

    Parameters
    ----------
    function : casadi.Function
        Input 0 is the state, inputs 1..k the signals ``inputs``; output 0 the next state,
        outputs 1..m the signals ``outputs`` (sizes must match; names are set to the signal
        names, keeping the function itself when they already are).
    inputs, outputs : sequence of Signal
    sample_time : float or None
        [s]; None only for a block without state.
    x0 : array_like, optional
        Initial state; default zeros.
    name : str, optional
        Default ``function.name()``.
    """

    exportable = True

    def __init__(self, function: ca.Function, inputs: Sequence[Signal],
                 outputs: Sequence[Signal], sample_time: float | None,
                 x0: Any = None, name: str | None = None) -> None:
        if not isinstance(function, ca.Function):
            raise ParameterError(f"CasadiBlock: function got {type(function).__name__}; "
                                 "allowed: casadi.Function")
        name = function.name() if name is None else name
        inputs, outputs = tuple(inputs), tuple(outputs)
        if function.n_in() != len(inputs) + 1 or function.n_out() != len(outputs) + 1:
            raise ParameterError(
                f"CasadiBlock {name!r}: the function has {function.n_in()} inputs and "
                f"{function.n_out()} outputs; allowed: {len(inputs) + 1} and "
                f"{len(outputs) + 1} (the state, then one per signal)")
        n_x = function.size1_in(0)
        if function.size1_out(0) != n_x:
            raise ParameterError(f"CasadiBlock {name!r}: state input has {n_x} entries, the "
                                 f"next state {function.size1_out(0)}; allowed: equal")
        for i, s in enumerate(inputs, start=1):
            if function.numel_in(i) != s.size:
                raise ParameterError(f"CasadiBlock {name!r}: input {s.name!r} declares size "
                                     f"{s.size}, the function takes {function.numel_in(i)}")
        for i, s in enumerate(outputs, start=1):
            if function.numel_out(i) != s.size:
                raise ParameterError(f"CasadiBlock {name!r}: output {s.name!r} declares size "
                                     f"{s.size}, the function gives {function.numel_out(i)}")
        self._init_ports(name, sample_time, inputs, outputs, n_x)
        want_in = [STATE_IN, *self.input_names]
        want_out = [STATE_OUT, *self.output_names]
        if function.name_in() != want_in or function.name_out() != want_out:
            sym = ca.SX if function.is_a("SXFunction") else ca.MX
            args = [sym.sym(n, function.sparsity_in(i)) for i, n in enumerate(want_in)]
            function = ca.Function(function.name(), args, function(*args), want_in, want_out)
        self._function = function
        x0 = np.zeros(n_x) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (n_x,) or not np.all(np.isfinite(x0)):
            raise ParameterError(f"CasadiBlock {name!r}: x0 got shape {x0.shape}; allowed: "
                                 f"{n_x} finite entries")
        self._x0 = x0
        self._depends: tuple[bool, ...] | None = None

    def initial_state(self) -> np.ndarray:
        return self._x0.copy()

    def step_function(self) -> ca.Function:
        return self._function

    def step(self, x: np.ndarray, *u: np.ndarray) -> tuple[np.ndarray, ...]:
        if len(u) != len(self.inputs):
            raise ParameterError(f"block {self.name!r}: step got {len(u)} inputs; allowed: "
                                 f"{len(self.inputs)} ({', '.join(self.input_names)})")
        out = self._function(np.asarray(x, float).reshape(-1),
                             *(np.asarray(v, float).reshape(-1) for v in u))
        if not isinstance(out, tuple):
            out = (out,)
        return tuple(np.array(o, dtype=float).reshape(-1) for o in out)

    def output_depends_on_inputs(self) -> tuple[bool, ...]:
        if self._depends is None:
            f = self._function
            sym = ca.SX if f.is_a("SXFunction") else ca.MX
            args = [sym.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
            outs = f(*args)
            outs = outs if isinstance(outs, tuple) else (outs,)
            u = ca.veccat(*args[1:]) if len(args) > 1 else sym(0, 1)
            self._depends = tuple(bool(u.numel()) and bool(ca.depends_on(o, u))
                                  for o in outs[1:])
        return self._depends

    @property
    def feedthrough(self) -> bool:  # type: ignore[override]
        return any(self.output_depends_on_inputs())


class PythonBlock(Block):
    """A block stepped in Python (e.g. a QP solve); it cannot be exported.

    Either give ``step`` (a callable ``(x, *u) -> (x_next, *y)``) or subclass and override
    :meth:`step` (and :meth:`reset`).

    Parameters
    ----------
    name : str
    sample_time : float or None
        [s].
    inputs, outputs : sequence of Signal
    step : callable, optional
    n_states : int
        Size of the state passed to and returned by ``step`` (0 when the block keeps its
        state inside itself, as a QP solver's warm start).
    x0 : array_like, optional
    reset : callable, optional
        Called by :meth:`reset`.
    feedthrough : bool
        False when no output depends on the inputs.
    """

    exportable = False

    def __init__(self, name: str, sample_time: float | None, inputs: Sequence[Signal],
                 outputs: Sequence[Signal], step: Callable[..., Sequence[Any]] | None = None,
                 *, n_states: int = 0, x0: Any = None, reset: Callable[[], None] | None = None,
                 feedthrough: bool = True) -> None:
        self._init_ports(name, sample_time, inputs, outputs, n_states)
        self._step_fn = step
        self._reset_fn = reset
        self.feedthrough = bool(feedthrough)
        x0 = np.zeros(self.n_states) if x0 is None else np.asarray(x0, float).reshape(-1)
        if x0.shape != (self.n_states,):
            raise ParameterError(f"PythonBlock {name!r}: x0 got shape {x0.shape}; allowed: "
                                 f"({self.n_states},)")
        self._x0 = x0

    def initial_state(self) -> np.ndarray:
        return self._x0.copy()

    def reset(self) -> None:
        if self._reset_fn is not None:
            self._reset_fn()

    def step(self, x: np.ndarray, *u: Any) -> tuple[np.ndarray, ...]:
        if self._step_fn is None:
            raise ParameterError(f"PythonBlock {self.name!r} was given no step function and "
                                 "does not override step()")
        out = tuple(self._step_fn(x, *u))
        if len(out) != len(self.outputs) + 1:
            raise ParameterError(f"PythonBlock {self.name!r}: step returned {len(out)} "
                                 f"values; allowed: {len(self.outputs) + 1} (x_next, "
                                 f"{', '.join(self.output_names)})")
        return tuple(np.asarray(o, dtype=float).reshape(-1) for o in out)


# --------------------------------------------------------------------------------------------
# Helpers that build blocks
# --------------------------------------------------------------------------------------------


def static_block(name: str, inputs: Sequence[Signal], outputs: Sequence[Signal],
                 expressions: Callable[..., Any], *,
                 sample_time: float | None = None) -> CasadiBlock:
    """A CasADi block without state: ``y = expressions(*u)`` on SX symbols.

    ``expressions`` receives one SX column per input and returns one expression (one
    output) or a sequence of them.
    """
    args = [ca.SX.sym(s.name, s.size) for s in inputs]
    ys = expressions(*args)
    if isinstance(ys, ca.SX | ca.DM) or np.isscalar(ys):
        ys = [ys]
    x = ca.SX.sym(STATE_IN, 0)
    fun = ca.Function(_ident(name), [x, *args], [x, *[ca.SX(y) for y in ys]],
                      [STATE_IN, *(s.name for s in inputs)],
                      [STATE_OUT, *(s.name for s in outputs)])
    return CasadiBlock(fun, inputs, outputs, sample_time, name=name)


def fixed_input(block: Block, signal: str, value: Any = 0.0, *,
                name: str | None = None) -> Block:
    """``block`` with its input ``signal`` fed a constant (default zeros).

    The result keeps the input (so it still fits wherever ``block`` did) but ignores it:
    ``fixed_input(controller, "road")`` is the road-blind controller.
    """
    port = block.input(signal)
    const = np.broadcast_to(np.asarray(value, dtype=float), (port.size,)).copy()
    if not np.all(np.isfinite(const)):
        raise ParameterError(f"fixed_input: value for {signal!r} got {value!r}; allowed: "
                             "finite numbers")
    source_name = f"{_ident(block.name)}_{signal}_fixed"
    source = static_block(source_name, [port], [port.renamed(f"{signal}_fixed")],
                          lambda _u: ca.DM(const))
    return connect([source, block], [(f"{source_name}.{signal}_fixed", f"{block.name}.{signal}")],
                   inputs=block.input_names, outputs=block.output_names,
                   name=name or block.name)


def _ident(text: str) -> str:
    out = "".join(ch if ch.isalnum() else "_" for ch in text)
    return out if out and not out[0].isdigit() else f"b_{out}"


# --------------------------------------------------------------------------------------------
# Composition
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Wiring:
    """Where every block input comes from: ("ext", name) or ("out", block, output)."""

    sources: tuple[tuple[tuple[Any, ...], ...], ...]
    outputs: tuple[tuple[int, str], ...]
    order: tuple[int, ...]


def _split(ref: str, blocks: Sequence[Block], kind: str) -> tuple[int | None, str]:
    if "." in ref:
        bname, sname = ref.split(".", 1)
        for i, b in enumerate(blocks):
            if b.name == bname:
                return i, sname
        raise ParameterError(f"connect: {kind} {ref!r} names block {bname!r}; blocks: "
                             f"{', '.join(b.name for b in blocks)}")
    return None, ref


def _find_output(ref: str, blocks: Sequence[Block], exclude: int | None = None
                 ) -> tuple[int, str] | None:
    idx, sname = _split(ref, blocks, "source")
    if idx is not None:
        blocks[idx].output(sname)
        return idx, sname
    found = [i for i, b in enumerate(blocks) if i != exclude and sname in b.output_names]
    if len(found) > 1:
        raise ParameterError(f"connect: signal {sname!r} is an output of blocks "
                             f"{[blocks[i].name for i in found]}; name one as 'block.signal'")
    return (found[0], sname) if found else None


def connect(blocks: Sequence[Block], connections: Sequence[tuple[str, str]] | None = None,
            inputs: Sequence[str | Signal] = (), outputs: Sequence[str] = (), *,
            name: str = "connected") -> Block:
    """Interconnect blocks into one (in the spirit of python-control's ``interconnect``).

    Parameters
    ----------
    blocks : sequence of Block
        Distinct names.  The composite's state is their states concatenated in this order.
    connections : sequence of (source, destination), optional
        Explicit wires ``("block.output", "block.input")``.  Every block input not wired
        explicitly is fed, by name, by the external input of that name if ``inputs`` lists
        it, else by the one other block output of that name.  ``None`` or ``()``: wire
        everything by name.
    inputs : sequence of str or Signal
        External inputs of the composite, by signal name (their ports are taken from the
        block inputs they feed) or as Signals.
    outputs : sequence of str
        Exposed outputs, ``"signal"`` or ``"block.signal"``; the composite's output keeps
        the signal name.
    name : str

    Returns
    -------
    Block
        A :class:`CasadiBlock` when every part is one, else a :class:`PythonBlock`.

    Raises
    ------
    ParameterError
        An input that nothing feeds (the message names it), a size or unit mismatch, a
        source that does not exist, ambiguous names, mixed sample times, or an algebraic
        loop through direct feedthrough.
    """
    blocks = list(blocks)
    if not blocks:
        raise ParameterError("connect: got no blocks; allowed: at least one Block")
    for b in blocks:
        if not isinstance(b, Block):
            raise ParameterError(f"connect: got {type(b).__name__}; allowed: Block")
    names = [b.name for b in blocks]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ParameterError(f"connect: block names {dup} repeat; allowed: distinct names")
    rates = {b.sample_time for b in blocks if b.sample_time is not None}
    if len(rates) > 1:
        raise ParameterError(f"connect {name!r}: blocks have sample times {sorted(rates)} s; "
                             "allowed: one common sample time")
    sample_time = rates.pop() if rates else None
    ext_ports: dict[str, Signal | None] = {}
    for item in inputs:
        if isinstance(item, Signal):
            ext_ports[item.name] = item
        else:
            ext_ports[str(item)] = None
    explicit: dict[tuple[int, str], tuple[int, str]] = {}
    for pair in connections or ():
        if len(pair) != 2:
            raise ParameterError(f"connect: connection {pair!r}; allowed: (source, "
                                 "destination) as 'block.signal' strings")
        src_ref, dst_ref = pair
        src = _find_output(src_ref, blocks)
        if src is None:
            raise ParameterError(f"connect {name!r}: source {src_ref!r} is no block's output")
        di, dname = _split(dst_ref, blocks, "destination")
        if di is None:
            cands = [i for i, b in enumerate(blocks) if dname in b.input_names]
            if len(cands) != 1:
                raise ParameterError(f"connect {name!r}: destination {dst_ref!r} is the input "
                                     f"of {len(cands)} blocks; name one as 'block.signal'")
            di = cands[0]
        blocks[di].input(dname)
        explicit[(di, dname)] = src
    sources: list[tuple[tuple[Any, ...], ...]] = []
    for i, b in enumerate(blocks):
        row = []
        for port in b.inputs:
            key = (i, port.name)
            if key in explicit:
                j, oname = explicit[key]
                _check_compatible(blocks[j].output(oname), port,
                                  f"connect {name!r}: {blocks[j].name}.{oname} -> "
                                  f"{b.name}.{port.name}")
                row.append(("out", j, oname))
                continue
            found = (None if port.name in ext_ports
                     else _find_output(port.name, blocks, exclude=i))
            if found is not None:
                j, oname = found
                _check_compatible(blocks[j].output(oname), port,
                                  f"connect {name!r}: {blocks[j].name}.{oname} -> "
                                  f"{b.name}.{port.name}")
                row.append(("out", j, oname))
            elif port.name in ext_ports:
                known = ext_ports[port.name]
                if known is None:
                    ext_ports[port.name] = port
                else:
                    _check_compatible(known, port, f"connect {name!r}: external input "
                                      f"{port.name!r} -> {b.name}.{port.name}")
                row.append(("ext", port.name))
            else:
                raise ParameterError(
                    f"connect {name!r}: input {port.name!r} of block {b.name!r} is not fed: "
                    f"no other block has an output {port.name!r} and it is not among the "
                    f"external inputs ({', '.join(ext_ports) or 'none'}); allowed: wire it in "
                    "connections or list it in inputs")
        sources.append(tuple(row))
    unused = [n for n, p in ext_ports.items() if p is None]
    if unused:
        raise ParameterError(f"connect {name!r}: external input(s) {unused} feed no block "
                             "input; allowed: names of block inputs")
    out_refs: list[tuple[int, str]] = []
    for ref in outputs:
        found = _find_output(ref, blocks)
        if found is None:
            known = ", ".join(f"{b.name}.{o}" for b in blocks for o in b.output_names)
            raise ParameterError(f"connect {name!r}: output {ref!r} is no block's output; "
                                 f"outputs: {known}")
        out_refs.append(found)
    out_ports = [blocks[j].output(o) for j, o in out_refs]
    onames = [p.name for p in out_ports]
    if len(set(onames)) != len(onames):
        raise ParameterError(f"connect {name!r}: exposed outputs {onames} repeat a name")
    in_ports = [p for p in ext_ports.values() if p is not None]
    wiring = _Wiring(tuple(sources), tuple(out_refs), _order(blocks, sources, name))
    if all(isinstance(b, CasadiBlock) for b in blocks):
        return _compose_casadi(blocks, wiring, in_ports, out_ports, sample_time, name)
    return _ComposedPythonBlock(blocks, wiring, in_ports, out_ports, sample_time, name)


def _order(blocks: Sequence[Block], sources: Sequence[tuple[tuple[Any, ...], ...]],
           name: str) -> tuple[int, ...]:
    """An evaluation order: a block goes after the blocks that feed it, except through an
    output that does not depend on its block's inputs (those are evaluated first)."""
    depends = [dict(zip(b.output_names, b.output_depends_on_inputs(), strict=True))
               for b in blocks]
    done: list[int] = []
    pending = list(range(len(blocks)))
    while pending:
        ready = next((i for i in pending if all(
            s[0] == "ext" or s[1] in done or not depends[s[1]][s[2]] for s in sources[i])),
            None)
        if ready is None:
            loop = ", ".join(blocks[i].name for i in pending)
            raise ParameterError(f"connect {name!r}: algebraic loop through blocks {loop} "
                                 "(each has direct feedthrough); allowed: a loop that passes a "
                                 "block whose outputs do not depend on its inputs")
        done.append(ready)
        pending.remove(ready)
    return tuple(done)


def _evaluate(blocks: Sequence[Block], wiring: _Wiring, xs: Sequence[Any],
              ext: dict[str, Any], call: Callable[[int, Any, list[Any]], Sequence[Any]],
              early_outputs: Callable[[int, Any], Sequence[Any]]) -> tuple[list[Any], dict]:
    """Evaluate every block once in ``wiring.order``; returns next states and outputs."""
    values: dict[tuple[int, str], Any] = {}
    for i, b in enumerate(blocks):  # outputs that depend on the state alone, first
        flags = b.output_depends_on_inputs()
        if not all(flags):
            for port, y, dep in zip(b.outputs, early_outputs(i, xs[i]), flags, strict=True):
                if not dep:
                    values[(i, port.name)] = y
    nxt: list[Any] = [None] * len(blocks)
    for i in wiring.order:
        args = [ext[s[1]] if s[0] == "ext" else values[(s[1], s[2])]
                for s in wiring.sources[i]]
        res = call(i, xs[i], args)
        nxt[i] = res[0]
        for port, y in zip(blocks[i].outputs, res[1:], strict=True):
            values.setdefault((i, port.name), y)
    return nxt, values


def _compose_casadi(blocks: Sequence[Block], wiring: _Wiring, in_ports: Sequence[Signal],
                    out_ports: Sequence[Signal], sample_time: float | None,
                    name: str) -> CasadiBlock:
    funs = [b.step_function() for b in blocks]
    sym = ca.SX if all(f.is_a("SXFunction") for f in funs) else ca.MX
    sizes = [b.n_states for b in blocks]
    x = sym.sym(STATE_IN, sum(sizes))
    bounds = np.cumsum([0, *sizes])
    xs = [x[int(bounds[i]):int(bounds[i + 1])] for i in range(len(blocks))]
    ext = {p.name: sym.sym(p.name, p.size) for p in in_ports}

    def call(i: int, xi: Any, args: list[Any]) -> Sequence[Any]:
        out = funs[i](xi, *args)
        return out if isinstance(out, tuple) else (out,)

    def early(i: int, xi: Any) -> Sequence[Any]:
        zero_inputs = [sym.zeros(p.size) for p in blocks[i].inputs]
        return call(i, xi, zero_inputs)[1:]

    nxt, values = _evaluate(blocks, wiring, xs, ext, call, early)
    ys = [values[ref] for ref in wiring.outputs]
    x_next = ca.vertcat(*nxt) if nxt else sym(0, 1)
    fun = ca.Function(_ident(name), [x, *ext.values()], [x_next, *ys],
                      [STATE_IN, *ext.keys()], [STATE_OUT, *(p.name for p in out_ports)])
    x0 = np.concatenate([b.initial_state() for b in blocks]) if blocks else np.zeros(0)
    return CasadiBlock(fun, in_ports, out_ports, sample_time, x0=x0, name=name)


class _ComposedPythonBlock(PythonBlock):
    """A composite with at least one Python part, evaluated numerically."""

    def __init__(self, blocks: Sequence[Block], wiring: _Wiring, in_ports: Sequence[Signal],
                 out_ports: Sequence[Signal], sample_time: float | None, name: str) -> None:
        self.parts = tuple(blocks)
        self._wiring = wiring
        sizes = [b.n_states for b in blocks]
        self._bounds = np.cumsum([0, *sizes])
        ft = any(p.feedthrough for p in blocks)
        super().__init__(name, sample_time, in_ports, out_ports, n_states=sum(sizes),
                         x0=np.concatenate([b.initial_state() for b in blocks]),
                         feedthrough=ft)

    def reset(self) -> None:
        for b in self.parts:
            b.reset()

    def step(self, x: np.ndarray, *u: Any) -> tuple[np.ndarray, ...]:
        x = np.asarray(x, float).reshape(-1)
        b = self._bounds
        xs = [x[int(b[i]):int(b[i + 1])] for i in range(len(self.parts))]
        ext = dict(zip(self.input_names, u, strict=True))

        def call(i: int, xi: Any, args: list[Any]) -> Sequence[Any]:
            return self.parts[i].step(xi, *args)

        def early(i: int, xi: Any) -> Sequence[Any]:
            zeros = [np.zeros(p.size) for p in self.parts[i].inputs]
            return self.parts[i].step(xi, *zeros)[1:]

        nxt, values = _evaluate(self.parts, self._wiring, xs, ext, call, early)
        x_next = np.concatenate([np.asarray(v, float).reshape(-1) for v in nxt])
        return (x_next, *(np.asarray(values[r], float).reshape(-1)
                          for r in self._wiring.outputs))

    def evaluation_times(self) -> np.ndarray | None:
        for p in self.parts:
            times = p.evaluation_times()
            if times is not None:
                return times
        return None


def series(*blocks: Block, name: str | None = None) -> Block:
    """Blocks in a chain: the outputs of each feed the inputs of the next by name.

    Inputs of a block that no earlier block provides become external inputs of the chain
    (one external input per name, shared by every block that takes it); the outputs are the
    last block's.
    """
    if len(blocks) < 2:
        raise ParameterError(f"series: got {len(blocks)} block(s); allowed: at least two")
    ext: list[str] = []
    wires: list[tuple[str, str]] = []
    for k, b in enumerate(blocks):
        for port in b.inputs:
            src = next((blocks[j] for j in range(k - 1, -1, -1)
                        if port.name in blocks[j].output_names), None)
            if src is not None:
                wires.append((f"{src.name}.{port.name}", f"{b.name}.{port.name}"))
            elif port.name not in ext:
                ext.append(port.name)
    if not wires:
        raise ParameterError(f"series: no output of {blocks[0].name!r} matches an input of "
                             f"{blocks[1].name!r} by name")
    return connect(blocks, wires, inputs=ext, outputs=blocks[-1].output_names,
                   name=name or "_".join(b.name for b in blocks))


def feedback(forward: Block, backward: Block | None = None, *, sign: float = -1.0,
             name: str | None = None) -> Block:
    """The closed loop ``u = r + sign · backward(y)``, ``y = forward(u)``.

    ``forward`` has one input and one output; ``backward`` (default: unity) one input of
    the forward output's size and one output of the forward input's size.  The closed loop
    has the input ``"reference"`` (the forward input's port renamed) and the forward
    output.  One of the two must have no direct feedthrough.
    """
    if len(forward.inputs) != 1 or len(forward.outputs) != 1:
        raise ParameterError(f"feedback: forward block {forward.name!r} has "
                             f"{len(forward.inputs)} inputs and {len(forward.outputs)} "
                             "outputs; allowed: one and one")
    u_port, y_port = forward.inputs[0], forward.outputs[0]
    sign = float(sign)
    parts: list[Block] = [forward]
    wires: list[tuple[str, str]] = []
    fb_name = f"{forward.name}_feedback_sum"
    ref = u_port.renamed("reference")
    if backward is None:
        measured = y_port.renamed("measured")
        wires.append((f"{forward.name}.{y_port.name}", f"{fb_name}.measured"))
    else:
        if len(backward.inputs) != 1 or len(backward.outputs) != 1:
            raise ParameterError(f"feedback: backward block {backward.name!r} needs one input "
                                 "and one output")
        parts.append(backward)
        measured = backward.outputs[0].renamed("measured")
        wires.append((f"{forward.name}.{y_port.name}",
                      f"{backward.name}.{backward.inputs[0].name}"))
        wires.append((f"{backward.name}.{backward.outputs[0].name}", f"{fb_name}.measured"))
    _check_compatible(measured, u_port.renamed("measured"), f"feedback {forward.name!r}")
    summing = static_block(fb_name, [ref, measured], [u_port.renamed("loop_input")],
                           lambda r, m: r + sign * m)
    parts.append(summing)
    wires.append((f"{fb_name}.loop_input", f"{forward.name}.{u_port.name}"))
    return connect(parts, wires, inputs=["reference"],
                   outputs=[f"{forward.name}.{y_port.name}"],
                   name=name or f"{forward.name}_closed_loop")


class WrappedPythonBlock(PythonBlock):
    """A Python block around an inner controller block whose outputs start with
    ``command``: its state is the inner state first, then its own; reset and evaluation
    times are the inner block's.  Subclasses give :meth:`step`."""

    def __init__(self, inner: Block, label: str, dt: float, inputs: Sequence[Signal],
                 command: Signal, x0: np.ndarray) -> None:
        super().__init__(label, dt, inputs, [command], n_states=x0.size, x0=x0)
        self.inner = inner
        self._n_c = inner.n_states
        self._k = 1 + inner.output_names.index("command")

    def reset(self) -> None:
        self.inner.reset()

    def evaluation_times(self) -> np.ndarray | None:
        return self.inner.evaluation_times()
