"""Progress of a long command on stderr: what is running and how far.

One line, rewritten in place (``\\r``), only when the stream is a terminal
and the user did not ask for quiet; otherwise nothing is written, so logs and
pipes stay clean. The standard library is enough for one line; a bar library
would add a dependency for no gain here.

``Progress`` is what every command hands to the library's callbacks:
``progress.stage(what, done, total)`` for ``dobopt.designs.design`` (its
``progress(what, done, total)``) and ``progress.counter(label)`` for the
``progress(done, total)`` callbacks of ``dobopt.tradeoff.tradeoff`` and the
simulator.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """One status line on a terminal's stderr.

    Parameters
    ----------
    command : str
        Prefix of every line, e.g. ``"design"``.
    quiet : bool
        Write nothing.
    stream : file, optional
        Default ``sys.stderr``; nothing is written unless ``stream.isatty()``.
    """

    def __init__(self, command: str, quiet: bool = False, stream: TextIO | None = None):
        self.command = command
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = not quiet and callable(isatty) and bool(isatty())
        self._width = 0
        self._start = time.monotonic()

    def show(self, text: str) -> None:
        """Replace the status line with ``command: text (elapsed)``."""
        if not self.enabled:
            return
        line = f"{self.command}: {text} ({time.monotonic() - self._start:.0f} s)"
        self.stream.write("\r" + line.ljust(self._width))
        self.stream.flush()
        self._width = len(line)

    def stage(self, what: str, done: int, total: int) -> None:
        """``what`` is running, the ``done + 1``-th of ``total`` stages (``design``'s callback)."""
        self.show(f"{what} ({done + 1}/{total})")

    def counter(self, label: str) -> Callable[[int, int], None]:
        """A ``progress(done, total)`` callback showing ``label done/total`` and the time left at this pace."""
        start = time.monotonic()

        def tick(done: int, total: int) -> None:
            spent = time.monotonic() - start
            left = f", about {spent * (total - done) / done:.0f} s left" if 0 < done < total else ""
            self.show(f"{label} {done}/{total}{left}")

        return tick

    def close(self) -> None:
        """Clear the status line (the command's output follows on a clean line)."""
        if self.enabled and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
        self._width = 0

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
