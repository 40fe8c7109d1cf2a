"""The [quality] section: a preset of the resolution-independent knobs, chosen from measured
speed against accuracy (tools/tradeoff.py; docs/speed-accuracy.md).

A preset only changes defaults: a key given in its own section (forcing.iterations,
forcing.marker_spacing, fluid.storage, particles.segments) wins over it. The resolution (the
particle diameter in cells) and tau stay the scene's own choice.
"""

import math
from dataclasses import dataclass

from warpfib.beam import MIN_SEGMENTS
from warpfib.scene.parts import Forcing
from warpfib.scene.tables import Table


@dataclass(frozen=True)
class Preset:
    """Defaults of the knobs a preset sets; segments_per_diameter None: the section readers' own
    default (DEFAULT_SEGMENTS)."""

    name: str | None
    iterations: int
    marker_spacing: float
    storage: str
    segments_per_diameter: float | None

    def segments(self, length: float, diameter: float, most: int) -> int | None:
        """Bending segments of a cylinder of that length and diameter, from MIN_SEGMENTS to `most`
        (the most of the shortest allowed length); None without a preset value."""
        if self.segments_per_diameter is None:
            return None
        return min(most, max(MIN_SEGMENTS, math.floor(self.segments_per_diameter * length / diameter + 0.5)))


NO_PRESET = Preset(None, Forcing.iterations, Forcing.marker_spacing, "fp32", None)
PRESETS = {
    "draft": Preset("draft", 1, 0.7, "fp16", 2.5),
    "standard": Preset("standard", 1, 0.5, "fp32", 5.0),
    "paper": Preset("paper", 1, 0.5, "fp32", 7.5),
}


def read_quality(t: Table) -> Preset:
    if "preset" not in t:
        return NO_PRESET
    return PRESETS[t.choice("preset", tuple(PRESETS))]
