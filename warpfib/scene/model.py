"""The validated scene: its parts (warpfib.scene.parts) as read from TOML by
warpfib.scene.sections, and the quantities derived from them."""

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warpfib import units
from warpfib.fluid import LatticeConfig
from warpfib.scene.checks import WARNINGS
from warpfib.scene.impeller import ImpellerSettings
from warpfib.scene.overrides import assign
from warpfib.scene.parts import ContactSettings, Domain, Flow, FluidSettings, Forcing, Output, Particles
from warpfib.scene.placement import AXES
from warpfib.scene.sections import read_sections
from warpfib.scene.tables import SceneError
from warpfib.units import LatticeUnits

TIP_SPEED = "blade-tip speed"  # the name of an impeller's speed among Scene.speeds()


@dataclass(frozen=True, eq=False)  # arrays inside: compare by identity
class Scene:
    """A validated scene. text: the TOML it came from; gravity: lattice units; units: the SI
    scale, or None for a scene in lattice units only; quality: the [quality] preset, if any."""

    name: str
    text: str
    domain: Domain
    fluid: FluidSettings
    gravity: tuple
    particles: Particles | None
    forcing: Forcing
    output: Output
    steps: int
    units: LatticeUnits | None = None
    contacts: ContactSettings = dataclasses.field(default_factory=ContactSettings)
    flow: Flow | None = None
    impeller: ImpellerSettings | None = None
    quality: str | None = None  # the [quality] preset the defaults came from

    @classmethod
    def load(cls, path, assignments=()) -> "Scene":
        """Read a scene file, with `table.key=value` assignments applied to its text (`--set`,
        warpfib.scene.overrides); OSError if it cannot be read, SceneError if it is not a valid scene."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as err:
            raise SceneError(f"not UTF-8 text: byte 0x{err.object[err.start]:02x} at offset {err.start}") from None
        for assignment in assignments:
            text = assign(text, assignment)
        return cls.from_text(text, name=path.stem)

    @classmethod
    def from_text(cls, text: str, name: str = "scene") -> "Scene":
        """Parse and validate scene TOML; SceneError names the first bad key."""
        return cls(name=name, text=text, **read_sections(text))

    def lattice_config(self) -> LatticeConfig:
        """The lattice of this scene; particles and an impeller need the per-cell force field of the
        immersed boundary."""
        faces = {f"{axis}{side}": kind for axis, kind in zip(AXES, self.domain.faces) for side in "-+"}
        return LatticeConfig(
            self.domain.shape,
            self.fluid.tau,
            self.fluid.collision,
            self.fluid.storage,
            faces=faces,
            wall_velocity=self.domain.wall_velocity,
            force_field=self.particles is not None or self.impeller is not None,
        )

    @property
    def breaks(self) -> bool:
        """Whether the scene's fibers break (particles.break_strain): a body slot a segment."""
        return self.particles is not None and self.particles.break_strain is not None

    def settling_velocity(self) -> float | None:
        """Stokes estimate of the particles' settling speed (an upper bound), None if none settle."""
        p, g = self.particles, float(np.linalg.norm(self.gravity))
        if p is None or p.motion != "free" or g == 0.0 or p.gamma == 1.0:
            return None
        return units.stokes_settling_velocity(g, p.gamma, p.volume, self.fluid.viscosity)

    def speeds(self) -> dict:
        """Estimates of the fastest lattice speeds the scene drives, by source; a source that does
        not apply is left out: the Stokes settling bound of the particles, twice a held
        superficial velocity (a duct's peak is 1.5-2.1 U), the fastest moving wall and an
        impeller's blade-tip speed."""
        speeds = {}
        if self.settling_velocity() is not None:
            speeds["Stokes settling bound"] = self.settling_velocity()
        if self.flow is not None:
            speeds["twice the superficial velocity"] = 2.0 * self.flow.superficial_velocity
        if self.domain.wall_velocity:
            speeds["fastest wall"] = max(math.hypot(*v) for v in self.domain.wall_velocity.values())
        if self.impeller is not None:
            speeds[TIP_SPEED] = self.impeller.tip_speed
        return speeds

    def mach(self) -> float:
        """Mach estimate of the fastest of `speeds()` (0 for a fluid left at rest)."""
        return units.mach(max(self.speeds().values(), default=0.0))

    def channel_depth(self) -> int | None:
        """W of Re_W: the narrowest wall-to-wall extent across the flow axis, None without walls."""
        if self.flow is None:
            return None
        domain = self.domain
        across = [
            n for k, (n, kind) in enumerate(zip(domain.shape, domain.faces)) if kind == "wall" and k != self.flow.axis
        ]
        return min(across, default=None)

    def derived(self) -> dict:
        """Lattice parameters of the scene, plain numbers and tuples; entries that do not apply
        (no particles, no gravity, rigid particles, no SI scale) are left out. All in lattice
        units but the SI cell size dx_m [m] and time step dt_s [s]."""
        nu, g = self.fluid.viscosity, float(np.linalg.norm(self.gravity))
        out = {
            "cells": self.domain.shape,
            "cell_count": self.domain.volume,
            "faces": self.domain.faces,
            "tau": self.fluid.tau,
            "viscosity": nu,
            "collision": self.fluid.collision,
            "storage": self.fluid.storage,
            "gravity": self.gravity,
        }
        p = self.particles
        if p is not None:
            heavy = g > 0.0 and p.gamma != 1.0
            out |= {"particle_count": p.count, "diameter": p.diameter}
            if p.length is not None:
                out["length"] = p.length
            out |= {
                "gamma": p.gamma,
                "particle_volume": p.volume,
                "particle_mass": p.mass,
                "solids_fraction": units.solids_fraction(p.count, p.volume, self.domain.volume),
                "viscous_time": units.viscous_time(p.diameter, nu),
            }
            if heavy:
                out["archimedes"] = units.archimedes(g, p.gamma, p.diameter, nu)
            if not p.rigid:
                out |= {"segments": p.segments, "bending_stiffness": p.bending_stiffness}
                out |= {name: value for name, value in (("sigma", p.sigma), ("chi", p.chi)) if value is not None}
                breakage = (("break_strain", p.break_strain), ("break_weibull_modulus", p.break_weibull_modulus))
                out |= {name: value for name, value in breakage if value is not None}
        u = self.settling_velocity()
        if u is not None:
            # the Stokes bound (`settling_velocity`), not the measured settling Reynolds number of the series
            out |= {
                "stokes_settling_velocity": u,
                "stokes_settling_reynolds": units.settling_reynolds(u, p.diameter, nu),
            }
        if self.flow is not None:
            speed = self.flow.superficial_velocity
            out |= {"flow_axis": AXES[self.flow.axis], "superficial_velocity": speed}
            if self.channel_depth() is not None:
                out["channel_reynolds"] = speed * self.channel_depth() / nu  # Re_W = U W / nu (Table 1)
        if self.impeller is not None:
            out |= self.impeller.derived(nu, g, p)
        out["mach"] = self.mach()
        if self.quality is not None:
            out["quality"] = self.quality
        if self.units is not None:
            out |= {"dx_m": self.units.dx, "dt_s": self.units.dt}
        return out

    def warnings(self) -> list:
        """Risky but allowed choices, one sentence each: the named checks of warpfib.scene.checks."""
        return [note for check in WARNINGS for note in check(self)]
