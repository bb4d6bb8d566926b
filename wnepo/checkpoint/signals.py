"""SIGTERM and SIGINT as a request to stop at the next iteration boundary, after a checkpoint.

A second signal of either kind while the first is pending gives up waiting: SIGINT raises
``KeyboardInterrupt`` at once and SIGTERM exits with status 143, without a checkpoint (the last periodic one
remains).

Example:
    >>> import os, signal
    >>> with StopRequest() as stop:
    ...     os.kill(os.getpid(), signal.SIGTERM)
    ...     stop.requested
    'SIGTERM'
"""

from __future__ import annotations

import signal
import sys
import threading

#: The exit status of a run stopped by each signal (128 + the signal number, the shells' convention).
EXIT_STATUS = {"SIGINT": 130, "SIGTERM": 143}


class StopRequest:
    """Installs the handlers while active (main thread only; elsewhere it never reports a request)."""

    def __init__(self):
        self.requested: str | None = None
        self._previous: dict = {}

    def _handle(self, signum, frame) -> None:
        name = signal.Signals(signum).name
        if self.requested is not None:
            if name == "SIGINT":
                raise KeyboardInterrupt
            sys.exit(EXIT_STATUS[name])
        self.requested = name
        print(f"wnepo: {name} received, stopping after a checkpoint at the end of the current iteration "
              f"(send it again to stop at once)", file=sys.stderr, flush=True)

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


__all__ = ["EXIT_STATUS", "StopRequest"]
