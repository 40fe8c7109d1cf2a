"""What evolves in a run: the clock, and every evolving part registered by name.

The model/state split: the parts of a run (the lattice, the bodies, the coupling filter, the
fiber, the contacts' extremes, the impeller's torque record, the flow control) are built once
from the scene and keep their constants to themselves; what changes from step to step is
registered here under the part's name, so the checkpoint (`State.state`, `State.load_state`),
the gather of a decomposed lattice (warpfib/parallel/fluid.py) and the graph replay
(warpfib/replay.py, `State.layout`) walk the parts instead of knowing them.

A part is anything with `state() -> dict` (host copies, every key under "<name>/") and
`load_state(state: dict)` (the keys it needs; a part that knows older checkpoints fills in
what they lack), and optionally `layout()`: the host values its launches are made with that
can change between steps (an array that grows, a flag set once), which a captured step
depends on.
"""

import numpy as np
import warp as wp

from warpfib.kernels import clock as kernels


class Clock:
    """The step count, on the host (`step`) and on the device (`array`: one int that every kernel
    needing the step reads, kernels/clock.py). The lattice step ticks both; a replayed pair of
    steps ticks the device's inside its graph and the host's with `replayed`."""

    def __init__(self, device=None):
        self.device = wp.get_device(device)
        self.array = wp.zeros(1, dtype=int, device=self.device)
        self.step = 0

    def tick(self):
        """One step on: the device's count as a launch in the step's stream, the host's now."""
        wp.launch(kernels.tick, 1, [self.array], device=self.device)
        self.step += 1

    def replayed(self, steps: int):
        """The host's count after `steps` steps replayed from a graph (which ticked the device's)."""
        self.step += int(steps)

    def set(self, step: int):
        """Both counts at `step` (a resumed run)."""
        self.step = int(step)
        self.array.fill_(self.step)


class Named:
    """A part whose own state() and from_state() use bare keys (RigidBodies): the name put in
    front of them and taken off again."""

    def __init__(self, name: str, part):
        self.name, self.part = name, part

    def state(self) -> dict:
        return {f"{self.name}/{key}": np.asarray(value) for key, value in self.part.state().items()}

    def load_state(self, state: dict):
        prefix = f"{self.name}/"
        self.part.from_state({k.removeprefix(prefix): v for k, v in state.items() if k.startswith(prefix)})


class State:
    """The clock and the evolving parts of a run, by name, in the order they were added."""

    def __init__(self, clock: Clock):
        self.clock = clock
        self.parts = {}

    def add(self, name: str, part):
        """Register `part` (module docstring) under `name`, which its checkpoint keys start with."""
        if name in self.parts:
            raise ValueError(f"a part named {name!r} is registered already")
        self.parts[name] = part
        return part

    def state(self) -> dict:
        """Every part's host copies: a checkpoint from which `load_state` resumes bit-identically."""
        state = {}
        for name, part in self.parts.items():
            values = part.state()
            stray = [key for key in values if not key.startswith(f"{name}/")]
            if stray:
                raise ValueError(f"part {name!r} gave keys outside {name}/: {', '.join(stray)}")
            state |= values
        return state

    def load_state(self, step: int, state: dict):
        """The clock at `step`, then every part from `state`."""
        self.clock.set(step)
        for part in self.parts.values():
            part.load_state(state)

    def layout(self) -> tuple:
        """The parts' layouts (module docstring): a captured step replays while this is unchanged."""
        return tuple((name, part.layout()) for name, part in self.parts.items() if hasattr(part, "layout"))
