"""The State (warpfib/state.py): its parts by name, the clock, and the pair replay
(warpfib/replay.py) that the lattice alone goes through too."""

import numpy as np
import pytest
import warp as wp

from test_fluid_cuda import make

from warpfib.state import Clock, State


def channel(device):
    return make(device, (9, 7, 6))


def test_the_lattice_alone_replays_pairs_to_the_eager_steps(monkeypatch):
    """Fluid.advance with its replay on (CPU captures): 11 steps (the first eager, then five
    pairs from the pair captured at the other buffer), then 1 eager and 4 from the first buffer
    (a second graph), equal to 16 eager steps bit for bit, the clock's counts at 16."""
    eager, replayed = channel("cpu"), channel("cpu")
    replayed.replay.on = True
    launched = []
    launch = wp.capture_launch
    monkeypatch.setattr(wp, "capture_launch", lambda graph: (launched.append(graph), launch(graph)))
    for _ in range(16):
        eager.step()
    replayed.advance(11)
    assert len(launched) == 5 and len(set(map(id, launched))) == 1
    replayed.advance(1)
    replayed.advance(4)
    assert len(launched) == 7 and len(set(map(id, launched))) == 2
    assert replayed.steps == eager.steps == int(replayed.clock.array.numpy()[0]) == 16
    np.testing.assert_array_equal(replayed.populations.numpy(), eager.populations.numpy())


def test_a_loaded_state_resumes_the_clock_and_the_parts():
    """State.load_state sets both counts of the clock and every part; its state() is what it loaded."""
    fluid = channel("cpu")
    state = State(fluid.clock)
    state.add("fluid", fluid)
    fluid.advance(3)
    saved = state.state()
    fluid.advance(4)
    state.load_state(3, saved)
    assert fluid.steps == int(fluid.clock.array.numpy()[0]) == 3
    np.testing.assert_array_equal(state.state()["fluid/populations"], saved["fluid/populations"])


class Part:
    def __init__(self, keys):
        self.keys = keys

    def state(self):
        return {key: np.zeros(1) for key in self.keys}

    def load_state(self, state):
        pass


def test_a_part_keeps_to_its_name():
    state = State(Clock("cpu"))
    state.add("flow", Part(["flow/force"]))
    with pytest.raises(ValueError, match="a part named 'flow' is registered already"):
        state.add("flow", Part([]))
    state.add("bodies", Part(["bodies/time", "coupling/load_force"]))
    with pytest.raises(ValueError, match=r"part 'bodies' gave keys outside bodies/: coupling/load_force"):
        state.state()
