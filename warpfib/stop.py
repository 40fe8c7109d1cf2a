"""Ctrl-C and SIGTERM as a request to stop: a flag that the run loop reads between whole steps.

The handler only records the signal. The run finishes the step it is in, and any output or
checkpoint write under way, then writes the checkpoint of that consistent step and exits 130
(warpfib.run). No exception is raised at some arbitrary line, so no step is cut in half and no
signal is swallowed by code that happens to catch exceptions. A second signal stops at once,
like a kill: every file of a run is complete at any instant (warpfib.io.atomic), so that loses
the steps since the last checkpoint and nothing else.

Outside a run, the `warpfib` command ends at once on either signal with EXIT_STATUS and one
line: `exit_at_once` is set up by `import warpfib` in that process, before Warp's slow import, so
that even a Ctrl-C in the first instant gives no traceback and SIGTERM no silent 143.
"""

import os
import signal
import sys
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


def started_as_the_command() -> bool:
    """This process runs the `warpfib` command: its console script, or python -m warpfib.cli."""
    argv = list(getattr(sys, "orig_argv", sys.argv))
    return os.path.basename(sys.argv[0]) == "warpfib" or any(
        option == "-m" and module == "warpfib.cli" for option, module in zip(argv, argv[1:])
    )


def exit_at_once():
    """SIGINT and SIGTERM end the process with EXIT_STATUS and one line (a StopRequest takes them
    over for a run, and hands them back)."""
    for number in SIGNALS:
        signal.signal(number, _exit)


def _exit(number, frame):
    os.write(2, f"warpfib: stopped by {signal.Signals(number).name}\n".encode())
    try:
        sys.stdout.flush()
    except Exception:  # interrupted inside a write of its own: what it held is lost, like a kill's
        pass
    os._exit(EXIT_STATUS)
