"""The step count on the device: one int, read by every kernel of a step that needs the step.

A kernel that depends on the step (the impeller's angle, the first step a load went non-finite,
a bending step counted out of range, the flow-rate control's interval) reads clock[0] instead of
taking the host's count as a launch argument. Every step then launches the same arguments, so a
captured pair of steps replays as the steps it was captured from (warpfib/replay.py). The host
side is warpfib/state.py's `Clock`.
"""

import warp as wp


@wp.kernel(enable_backward=False)
def tick(clock: wp.array(dtype=int)):
    """One thread: the next step."""
    clock[0] = clock[0] + 1
