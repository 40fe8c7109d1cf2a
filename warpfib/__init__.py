"""warpfib: particle-resolved suspensions of flexible cylinders on NVIDIA Warp.

Importing warpfib initialises Warp quietly: no start-up banner and no "Module ... load" lines
(warp.config.log_level at LOG_WARNING), and no notice that the CUDA driver is missing on a
machine without a GPU, where the CPU device is what warpfib runs on. Warp's warnings and errors
still print; set warp.config.log_level back to warp.LOG_INFO for its messages.
"""

from warpfib import stop

if stop.started_as_the_command():
    stop.exit_at_once()  # first: the imports below take a while

import os  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402

import warp as wp  # noqa: E402

__version__ = "0.1.0"

NO_DRIVER_NOTICE = "Could not find or load the NVIDIA CUDA driver"


def _init_warp_quietly():
    """wp.init() with Warp's info messages off; its native stderr is passed on without the
    missing-driver notice (printed by the native library, so below Python's reach)."""
    wp.config.log_level = wp.LOG_WARNING
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to filter
        wp.init()
        return
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            lines = captured.read().decode(errors="replace").splitlines(keepends=True)
            sys.stderr.writelines(line for line in lines if NO_DRIVER_NOTICE not in line)


_init_warp_quietly()
