"""A design is built once: derived artefacts cached in-process by a hash of their inputs.

The symbolic derivation of the full-car RMPC (:func:`ehas.design.rmpc.derive_rmpc`, with
its design report: relative degrees, error roots, closed-loop modes) takes a second or more
and its result depends on nothing but the parameter set, the design choices and the
controller period.  :func:`rmpc_controller` keys the derived
:class:`~ehas.design.fullcar.rmpc.RMPCController` (law, force law and design report) by
the SHA-256 of the ``repr`` of those inputs (frozen dataclasses of floats, tuples and
strings, whose ``repr`` round-trips every float exactly), so ``ehas check`` derives its
design once and ``ehas codegen`` once.

The cache holds at most :data:`MAX_ENTRIES` designs per process (least recently used
first out).  A derived controller is never mutated by its users: every run composes it
into a new closed-loop controller (:func:`ehas.design.fullcar.force_loop.for_plant`).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Callable
from typing import TypeVar

from ehas.design.fullcar.rmpc import FullCarDesign, RMPCController
from ehas.design.fullcar.rmpc_paper import PaperRMPCController, default_design
from ehas.design.fullcar.rmpc_paper import rmpc_controller as _derive
from ehas.models.params import SuspensionParams

__all__ = ["DesignCache", "MAX_ENTRIES", "design_key", "rmpc_controller", "DEFAULT_CACHE"]

MAX_ENTRIES = 16
"""Designs kept per process."""

T = TypeVar("T")


def design_key(kind: str, *parts: object) -> str:
    """SHA-256 (hex) of ``kind`` and the ``repr`` of every part."""
    text = "\x1f".join([kind, *(repr(p) for p in parts)])
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class DesignCache:
    """A bounded in-process map from :func:`design_key` to a derived artefact."""

    def __init__(self, max_entries: int = MAX_ENTRIES) -> None:
        self.max_entries = int(max_entries)
        self._items: OrderedDict[str, object] = OrderedDict()
        self.builds = 0
        """How many artefacts this cache has built (misses)."""

    def get_or_build(self, key: str, build: Callable[[], T]) -> T:
        """The artefact under ``key``, built by ``build()`` on the first request."""
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key]  # type: ignore[return-value]
        value = build()
        self.builds += 1
        self._items[key] = value
        while len(self._items) > self.max_entries:
            self._items.popitem(last=False)
        return value

    def clear(self) -> None:
        """Forget every artefact."""
        self._items.clear()

    def __len__(self) -> int:
        return len(self._items)


DEFAULT_CACHE = DesignCache()
"""The process's cache, used when no other is passed."""


def rmpc_controller(params: SuspensionParams, *, robust: bool, sample_time: float,
                    design: FullCarDesign | None = None,
                    cache: DesignCache | None = None
                    ) -> RMPCController | PaperRMPCController:
    """The full-car RMPC of ``params`` and ``design``, derived once per process.

    Parameters
    ----------
    params : SuspensionParams
    robust : bool
        With the FLS and robust terms (``rmpc``) or without (``rmpc-nominal``).
    sample_time : float
        Controller period [s].
    design : FullCarDesign, optional
        Force-rate or force-level design; default
        :func:`~ehas.design.fullcar.rmpc_paper.default_design`.
    cache : DesignCache, optional
        Default :data:`DEFAULT_CACHE`.

    The design's warnings (poorly damped modes) are issued at the derivation only; the
    design report (``.modes``, ``.rmpc.error_damping``) carries them afterwards.
    """
    design = default_design() if design is None else design
    key = design_key("rmpc-controller", params, design, bool(robust), float(sample_time))

    def build() -> RMPCController | PaperRMPCController:
        return _derive(params, robust=robust, sample_time=sample_time, design=design)

    return (cache or DEFAULT_CACHE).get_or_build(key, build)
