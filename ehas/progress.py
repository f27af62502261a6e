"""Progress of long commands on stderr: a bar with the current stage and ETA, or lines.

On a terminal the progress is a `tqdm <https://tqdm.github.io>`_ bar: the stage running
now, the stages done out of those planned, the elapsed time and the estimated time left.
When stderr is not a terminal (a log file, a pipe, CI) the same events are plain lines,
``stage bump: lqr … done in 0.8 s``, and only when asked: the ``ehas`` commands show
progress on a terminal unless ``--json`` is given, and ``--progress`` turns it on anywhere.
Nothing of it ever goes to stdout, which carries the results (and only JSON under
``--json``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, TextIO

__all__ = ["Progress", "progress_for_cli"]


def _is_terminal(stream: Any) -> bool:
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty()) if callable(isatty) else False
    except (OSError, ValueError):
        return False


class Progress:
    """Stage timing on stderr; silent when disabled.

    Use :meth:`plan` to announce how many stages follow (that gives the bar its ETA), then
    :meth:`stage` around each stage or :meth:`advance` when one finished elsewhere (a
    worker process), and :meth:`close` at the end.

    Parameters
    ----------
    enabled : bool
        Show anything at all.
    stream : text stream, optional
        Where to write (default ``sys.stderr``); never stdout.
    bar : bool, optional
        A live bar (tqdm) rather than one line per stage; default: when ``stream`` is a
        terminal.
    """

    def __init__(self, enabled: bool = True, stream: TextIO | None = None, *,
                 bar: bool | None = None) -> None:
        self.enabled = bool(enabled)
        self.stream = stream if stream is not None else sys.stderr
        self.bar = self.enabled and (_is_terminal(self.stream) if bar is None else bool(bar))
        self._tqdm: Any = None
        self._start = time.perf_counter()

    def plan(self, total: int, label: str = "") -> None:
        """Announce ``total`` stages (a bar of that length, with an ETA)."""
        self._start = time.perf_counter()
        if not self.enabled:
            return
        if self.bar:
            from tqdm import tqdm

            self.close()
            self._tqdm = tqdm(total=int(total), desc=label, file=self.stream, leave=True,
                              dynamic_ncols=True, unit="stage",
                              bar_format="{desc:<36.36} {n_fmt}/{total_fmt} |{bar}| "
                                         "{elapsed}<{remaining}")
        else:
            print(f"{label}: {total} stages", file=self.stream, flush=True)

    def _describe(self, label: str) -> None:
        if self._tqdm is not None:
            self._tqdm.set_description_str(label, refresh=True)

    def advance(self, label: str) -> None:
        """One planned stage (``label``) finished (e.g. in a worker process)."""
        if not self.enabled:
            return
        if self._tqdm is not None:
            self._tqdm.set_description_str(label, refresh=False)
            self._tqdm.update(1)
        else:
            print(f"stage {label} … done at {time.perf_counter() - self._start:.1f} s",
                  file=self.stream, flush=True)

    @contextmanager
    def stage(self, label: str) -> Iterator[None]:
        """Time the stage ``label`` (one step of the plan, if one was made)."""
        start = time.perf_counter()
        if not self.enabled:
            yield
            return
        own = None
        if self._tqdm is not None:
            self._describe(label)
        elif self.bar:  # a stage outside a plan: a bar without length shows the elapsed time
            from tqdm import tqdm

            own = tqdm(total=None, desc=label, file=self.stream, leave=False,
                       bar_format="{desc} … {elapsed}")
        else:
            print(f"stage {label} …", end="", file=self.stream, flush=True)
        try:
            yield
        except BaseException:
            if own is not None:
                own.close()
            if self._tqdm is None and not self.bar:
                print(" failed", file=self.stream, flush=True)
            elif self.bar:
                print(f"stage {label} failed", file=self.stream, flush=True)
            raise
        seconds = time.perf_counter() - start
        if own is not None:
            own.close()
            print(f"stage {label} … done in {seconds:.1f} s", file=self.stream, flush=True)
        elif self._tqdm is not None:
            self._tqdm.update(1)
        else:
            print(f" done in {seconds:.1f} s", file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar (if any)."""
        if self._tqdm is not None:
            self._tqdm.close()
            self._tqdm = None


def progress_for_cli(*, json_output: bool, asked: bool = False,
                     stream: TextIO | None = None) -> Progress:
    """The progress of an ``ehas`` command.

    Shown on a terminal unless ``json_output``; shown anywhere when ``asked``
    (``--progress``).
    """
    stream = stream if stream is not None else sys.stderr
    enabled = asked or (not json_output and _is_terminal(stream))
    return Progress(enabled, stream)
