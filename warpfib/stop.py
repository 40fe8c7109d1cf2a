"""Ctrl-C and SIGTERM as a request to stop: a flag that the run loop reads between whole steps.

The handler only records the signal. The run finishes the step it is in, and any output or
checkpoint write under way, then writes the checkpoint of that consistent step and exits 130
(warpfib.run). No exception is raised at some arbitrary line, so no step is cut in half and no
signal is swallowed by code that happens to catch exceptions. A second signal stops at once,
like a kill: every file of a run is complete at any instant (warpfib.io.atomic), so that loses
the steps since the last checkpoint and nothing else.
"""

import os
import signal
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_STATUS = 130


class StopRequest:
    """While entered (on the main thread), SIGINT and SIGTERM set `signal` instead of raising."""

    def __init__(self):
        self.signal = None
        self._previous = {}

    @property
    def requested(self) -> bool:
        return self.signal is not None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():  # only it may take signals
            self._previous = {number: signal.signal(number, self._handle) for number in SIGNALS}
        return self

    def __exit__(self, *exc):
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous = {}

    def _handle(self, number, frame):
        if self.requested:
            os.write(2, b"warpfib: stopped at once; the run directory keeps its last checkpoint\n")
            os._exit(EXIT_STATUS)
        self.signal = number
        os.write(2, b"warpfib: stopping after this step (again to stop at once)\n")
