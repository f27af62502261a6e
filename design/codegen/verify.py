"""Verification of a compiled law against its Python (CasADi) reference.

:func:`verify` compares outputs element by element, ``|c - r| <= atol + rtol |r|``, at
recorded or random inputs; :func:`float_rtol` is the tolerance of a float build.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ehas.design.codegen._common import EPS_DOUBLE, EPS_FLOAT
from ehas.errors import CodegenError, ParameterError
from ehas.solvers.compile import NativeFunction

__all__ = ["EPS_DOUBLE", "EPS_FLOAT", "DOUBLE_RTOL", "OutputError", "VerificationReport",
           "float_rtol", "verify"]

DOUBLE_RTOL = 1e-12
"""Relative tolerance of a double build against CasADi's virtual machine: the C code
performs the same operations in the same order, compiled without ``-ffast-math`` and, with
``-std=c99``, without FMA contraction, so on the same libm the results agree to the last
bit; 1e-12 (about 4500 ulp) leaves room for another libm or FMA contraction on other
targets while still catching any real change of the law."""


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
    compiled: ca.Function | NativeFunction,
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
        rtol = DOUBLE_RTOL if precision == "double" else float_rtol(reference)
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
