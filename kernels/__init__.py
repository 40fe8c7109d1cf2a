"""Warp device code of warpfib, packaged as `warpfib.kernels`."""
