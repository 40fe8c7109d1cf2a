"""Steps replayed two at a time from captured graphs.

A step of the lattice swaps its two population buffers, so two consecutive steps return to the
buffers they started from; when a step launches kernels alone (it reads nothing back, allocates
nothing, and takes its step number from the device's clock), every pair of steps launches what
the pair before it launched, and one captured pair replays as all of them: a CUDA graph on a
GPU (Warp replays CPU captures too, which the tests use).
"""

import warp as wp

# Graphs kept: one a buffer parity. A layout that changes (a grown array) is captured anew,
# and the oldest graph, captured with the old layout, goes.
KEPT_GRAPHS = 2


class PairReplay:
    """`advance(n)`: n calls of `step` (one step: kernel launches only), pairs of them replayed.

    clock: the run's Clock (warpfib/state.py), whose host count the replayed steps move on;
    layout() -> the host values the launches are made with (the lattice buffer among them,
    State.layout): a pair captured under one layout replays only under the same. on: whether
    pairs replay at all. Eager steps: the first after the set-up or `reset` (it loads the kernels
    and makes the host values that then stay, such as a difference's first term), an odd one
    left over, and all of them while `on` is off.
    """

    def __init__(self, step, clock, layout, on: bool):
        self.step, self.clock, self.layout, self.on = step, clock, layout, on
        self._graphs = {}  # layout at the first step of the pair -> graph
        self._warm = False

    def reset(self):
        """The next step is eager (the state was loaded anew)."""
        self._warm = False

    def advance(self, n: int):
        end = self.clock.step + n
        while self.clock.step < end:
            left = end - self.clock.step
            if left < 2 or not (self.on and self._warm):
                self.step()
                self._warm = True
                continue
            layout = self.layout()
            graph = self._graphs.get(layout)
            if graph is None:
                self._capture(layout)
                continue
            pairs = left // 2
            for _ in range(pairs):
                wp.capture_launch(graph)
            self.clock.replayed(2 * pairs)

    def _capture(self, layout):
        """Capture the next two steps (the host's share of them runs now), then launch them."""
        with wp.ScopedCapture(device=self.clock.device) as capture:
            self.step()
            self.step()
        if len(self._graphs) == KEPT_GRAPHS:
            del self._graphs[next(iter(self._graphs))]
        self._graphs[layout] = capture.graph
        wp.capture_launch(capture.graph)
