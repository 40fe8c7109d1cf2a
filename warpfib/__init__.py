"""warpfib: particle-resolved suspensions of flexible cylinders on NVIDIA Warp."""

__version__ = "0.1.0"
