"""Scene files: load a TOML case, validate it once, return an immutable Scene.

A scene holds physics and process only (materials, particles, geometry,
ordered stages, measurements, numerics); how to launch it is never part of it.
All quantities are SI: m, kg, s, Pa, J.

Validation happens here and nowhere else.  Every problem is reported as
``FILE: field.path: reason (got VALUE)``, unknown keys are rejected, and
names that could end up in a LIGGGHTS deck are restricted to plain
identifiers, because LIGGGHTS executes whatever a deck line says (``shell``).
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
import warnings
from pathlib import Path
from typing import Annotated, Literal, Union

import numpy as np

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from .errors import SceneError
from .hertz import effective_modulus

# Words LIGGGHTS reads as commands or that our decks generate themselves; a
# user name equal to one of them is refused so that no generated line can be
# confused with a command even in a diagnostic.
RESERVED_NAMES = {
    "shell", "include", "jump", "label", "next", "print", "run", "variable",
    "fix", "unfix", "clear", "quit", "if", "python", "log", "echo", "write_restart",
    "write_data", "read_data", "read_restart", "region", "group", "all", "none",
    "dump", "undump", "thermo", "units", "atom_style", "partition", "processors",
}
NAME_PATTERN = r"^[A-Za-z][A-Za-z0-9_]{0,31}$"

Name = Annotated[str, Field(pattern=NAME_PATTERN)]
Vec3 = tuple[float, float, float]


def _nonzero_vec(v):
    if not any(v):
        raise ValueError("must not be zero (use a run stage to wait)")
    return v


#: a vector that moves something (a move's velocity, a wiggle's amplitude): not all zero
MotionVec3 = Annotated[Vec3, AfterValidator(_nonzero_vec)]
Vec2 = tuple[float, float]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]

# LIGGGHTS-PUBLIC refuses Young's moduli at or below this value in SI units.
LIGGGHTS_MIN_YOUNGS = 5e6


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _check_name(value: str) -> str:
    if value.lower() in RESERVED_NAMES:
        raise ValueError(f"'{value}' is a LIGGGHTS command word; choose another name")
    return value


class Material(Strict):
    density: PositiveFloat  # kg/m^3
    youngs_modulus: PositiveFloat  # Pa
    poisson_ratio: float

    @field_validator("poisson_ratio")
    @classmethod
    def _poisson(cls, v: float) -> float:
        if not (0.0 < v < 0.5):
            raise ValueError(f"must be in (0, 0.5), got {v}")
        return v

    @field_validator("youngs_modulus")
    @classmethod
    def _youngs(cls, v: float) -> float:
        if v <= LIGGGHTS_MIN_YOUNGS:
            raise ValueError(f"must be > {LIGGGHTS_MIN_YOUNGS:g} Pa (LIGGGHTS' lower limit in SI units), got {v:g}")
        return v

    @property
    def shear_modulus(self) -> float:
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))


class Contact(Strict):
    """Properties of one material pair (order does not matter)."""

    materials: tuple[Name, Name]
    restitution: float
    friction: NonNegFloat
    rolling_friction: NonNegFloat | None = None
    #: SJKR cohesion (LIGGGHTS ``cohesion sjkr``): energy density in J/m^3; a touching
    #: pair attracts with this times the area of its contact circle
    cohesion_energy_density: NonNegFloat | None = None

    @field_validator("restitution")
    @classmethod
    def _e(cls, v: float) -> float:
        if not (0.0 < v <= 1.0):
            raise ValueError(f"must be in (0, 1], got {v}")
        return v


class ConstantSize(Strict):
    kind: Literal["constant"]
    radius: PositiveFloat


class DiscreteSize(Strict):
    kind: Literal["discrete"]
    radii: tuple[PositiveFloat, ...]
    fractions: tuple[PositiveFloat, ...]
    basis: Literal["mass", "number"] = "mass"

    @model_validator(mode="after")
    def _lengths(self):
        if len(self.radii) != len(self.fractions) or not self.radii:
            raise ValueError("radii and fractions must be non-empty and of equal length")
        if len(set(self.radii)) != len(self.radii):
            raise ValueError("radii must be distinct")
        if abs(sum(self.fractions) - 1.0) > 1e-6:
            raise ValueError(f"fractions must sum to 1, got {sum(self.fractions):.6g}")
        return self


class LognormalSize(Strict):
    """Lognormal in radius, truncated to [min_radius, max_radius].

    Both engines use the same discretisation into ``bins`` classes of equal
    width in ln(r), each weighted by the truncated distribution's probability
    of that bin (by number or by mass, per ``basis``), represented by the
    bin's geometric-mean radius.  LIGGGHTS only has constant-radius particle
    templates, so this is how it is rendered there too.
    """

    kind: Literal["lognormal"]
    median_radius: PositiveFloat
    sigma: PositiveFloat  # standard deviation of ln(r)
    min_radius: PositiveFloat
    max_radius: PositiveFloat
    bins: Annotated[int, Field(ge=1, le=20)] = 6
    basis: Literal["mass", "number"] = "number"

    @model_validator(mode="after")
    def _range(self):
        if not self.min_radius < self.max_radius:
            raise ValueError("min_radius must be < max_radius")
        return self


SizeDistribution = Annotated[
    Union[ConstantSize, DiscreteSize, LognormalSize], Field(discriminator="kind")
]


class Particles(Strict):
    material: Name
    size: SizeDistribution

    def classes(self) -> tuple[tuple[float, ...], tuple[float, ...], str]:
        """(radii m, fractions, basis) of the discrete classes both engines insert."""
        s = self.size
        if isinstance(s, ConstantSize):
            return (s.radius,), (1.0,), "number"
        if isinstance(s, DiscreteSize):
            return tuple(s.radii), tuple(s.fractions), s.basis
        lo, hi = math.log(s.min_radius), math.log(s.max_radius)
        edges = [lo + (hi - lo) * k / s.bins for k in range(s.bins + 1)]
        mu = math.log(s.median_radius)

        def cdf(x: float) -> float:
            return 0.5 * (1.0 + math.erf((x - mu) / (s.sigma * math.sqrt(2.0))))

        radii = [math.exp(0.5 * (a + b)) for a, b in zip(edges[:-1], edges[1:])]
        number = [cdf(b) - cdf(a) for a, b in zip(edges[:-1], edges[1:])]
        if s.basis == "mass":
            weights = [n * r**3 for n, r in zip(number, radii)]
        else:
            weights = number
        total = sum(weights)
        if total <= 0:
            raise ValueError("truncation range holds no probability")
        return tuple(radii), tuple(w / total for w in weights), s.basis

    @property
    def min_radius(self) -> float:
        return min(self.classes()[0])

    @property
    def max_radius(self) -> float:
        return max(self.classes()[0])

    def number_fractions(self) -> tuple[float, ...]:
        radii, fr, basis = self.classes()
        if basis == "number":
            return fr
        n = [f / r**3 for f, r in zip(fr, radii)]
        return tuple(x / sum(n) for x in n)

    def mean_volume(self) -> float:
        radii, _, _ = self.classes()
        return sum(f * 4.0 / 3.0 * math.pi * r**3 for f, r in zip(self.number_fractions(), radii))


# ---------------------------------------------------------------- geometry
def _nonzero(v: float) -> float:
    if v == 0:
        raise ValueError("must not be zero (leave it out for a wall at rest)")
    return v


NonZeroFloat = Annotated[float, Field(allow_inf_nan=False), AfterValidator(_nonzero)]


class Shear(Strict):
    """A primitive wall that slides along itself at ``speed`` (m/s) in the direction of
    ``axis``, for the whole run (LIGGGHTS ``fix wall/gran ... shear <axis> <speed>``): it
    stays where it is, its surface moves, as a conveyor belt's or a shear cell's does."""
    axis: Literal["x", "y", "z"]
    speed: NonZeroFloat  # m/s


class PlaneWall(Strict):
    kind: Literal["plane"]
    name: Name
    material: Name
    axis: Literal["x", "y", "z"]
    position: float  # m
    shear: Shear | None = None  # the plane sliding along itself (axis in the plane)

    @model_validator(mode="after")
    def _shear_in_plane(self):
        if self.shear is not None and self.shear.axis == self.axis:
            raise ValueError(f"shear.axis: '{self.axis}' is the normal of this {self.axis}-plane; "
                             "a plane can only slide along itself (one of the other two axes)")
        return self


class CylinderWall(Strict):
    kind: Literal["cylinder"]
    name: Name
    material: Name
    axis: Literal["x", "y", "z"]
    radius: PositiveFloat  # m
    center: Vec2  # m, the two coordinates other than the axis
    shear: Shear | None = None  # the cylinder sliding along its axis (shear.axis = axis)
    spin: NonZeroFloat | None = None  # rad/s about its axis, right-handed (x and z cylinders)

    @model_validator(mode="after")
    def _one_motion(self):
        if self.shear is not None and self.shear.axis != self.axis:
            raise ValueError(f"shear.axis: a {self.axis}-cylinder slides along its own axis only "
                             f"(shear.axis = '{self.axis}'); to turn it use spin (rad/s)")
        if self.shear is not None and self.spin is not None:
            raise ValueError("spin: a primitive cylinder either slides (shear) or spins, not both "
                             "(LIGGGHTS' fix wall/gran takes one shear keyword)")
        if self.spin is not None and self.axis == "y":
            # primitive_wall_definitions.h hands a ycylinder's radial offset over as (z, x)
            # for (x, z): checked, the wall velocity LIGGGHTS applies points along the radius
            raise ValueError("spin: LIGGGHTS 3.8 spins a y-cylinder wrongly (its radial offset's "
                             "x and z are swapped: the wall velocity it applies points along the "
                             "radius, not round it); use an x or z cylinder, or a turning mesh")
        return self


class HopperWall(Strict):
    """A conical hopper (or flat-bottomed silo when cone_height = 0) on the z axis.

    Built as a triangle mesh: a flat annulus (flat silo) or a cone frustum from
    the orifice (z = z_orifice, diameter orifice_diameter) up to the barrel
    (diameter barrel_diameter), then a cylindrical barrel of barrel_height.
    """

    kind: Literal["hopper"]
    name: Name
    material: Name
    center: Vec2 = (0.0, 0.0)
    z_orifice: float
    orifice_diameter: PositiveFloat
    barrel_diameter: PositiveFloat
    cone_height: NonNegFloat
    barrel_height: PositiveFloat
    segments: Annotated[int, Field(ge=8, le=720)] = 48

    @model_validator(mode="after")
    def _sizes(self):
        if self.orifice_diameter >= self.barrel_diameter:
            raise ValueError("orifice_diameter must be smaller than barrel_diameter")
        return self


class StlWall(Strict):
    kind: Literal["stl"]
    name: Name
    material: Name
    file: str  # relative to the case file
    units: Literal["m", "mm", "cm"]
    scale: PositiveFloat = 1.0


class DieTableWall(Strict):
    """A horizontal table at height ``z`` with a rectangular die cavity (open top).

    Built as a triangle mesh: the table top ``lo``..``hi`` (x, y) minus the die
    opening ``die_lo``..``die_hi``, the die's four side walls and its floor at
    ``z - die_depth``.  The top is split on the grid of the die's edges, so every
    triangle edge is shared whole (no T-junctions for the contact code).
    """

    kind: Literal["die_table"]
    name: Name
    material: Name
    z: float  # m, table top
    lo: Vec2  # m, table corner (x, y)
    hi: Vec2
    die_lo: Vec2  # m, die opening corner (x, y)
    die_hi: Vec2
    die_depth: PositiveFloat  # m

    @model_validator(mode="after")
    def _inside(self):
        if not all(a < b for a, b in zip(self.lo, self.hi)):
            raise ValueError("lo must be below hi in x and y")
        if not all(a < b for a, b in zip(self.die_lo, self.die_hi)):
            raise ValueError("die_lo must be below die_hi in x and y")
        if not all(lo < a and b < hi for lo, a, b, hi in zip(self.lo, self.die_lo, self.die_hi, self.hi)):
            raise ValueError("the die opening must lie strictly inside the table")
        return self

    @property
    def die_volume(self) -> float:
        """Cavity volume (m^3)."""
        return (self.die_hi[0] - self.die_lo[0]) * (self.die_hi[1] - self.die_lo[1]) * self.die_depth


class ShoeWall(Strict):
    """A feed shoe: a rectangular box open at the top and the bottom (four side walls).

    Inner footprint ``lo``..``hi`` (x, y), from ``z_bottom`` (a small gap above the
    table) up ``height``.  Filled with powder by a ``fill`` stage, moved by ``move``
    stages.
    """

    kind: Literal["shoe"]
    name: Name
    material: Name
    lo: Vec2  # m
    hi: Vec2
    z_bottom: float  # m
    height: PositiveFloat  # m

    @model_validator(mode="after")
    def _order(self):
        if not all(a < b for a, b in zip(self.lo, self.hi)):
            raise ValueError("lo must be below hi in x and y")
        return self


class DrumWall(Strict):
    """A closed drum: a cylinder of ``radius`` and ``length`` about an axis through
    ``center`` (its middle), with both ends closed by flat caps.

    Built as a triangle mesh (``segments`` sides, the mantle's nodes on the radius);
    turned by ``rotate`` stages (about its own axis unless the stage says otherwise).
    """

    kind: Literal["drum"]
    name: Name
    material: Name
    center: Vec3  # m
    axis: Literal["x", "y", "z"]
    radius: PositiveFloat  # m
    length: PositiveFloat  # m
    segments: Annotated[int, Field(ge=8, le=720)] = 48

    @property
    def axis_vector(self) -> Vec3:
        return tuple(1.0 if a == self.axis else 0.0 for a in "xyz")


Wall = Annotated[Union[PlaneWall, CylinderWall, HopperWall, StlWall, DieTableWall, ShoeWall, DrumWall],
                 Field(discriminator="kind")]
MESH_WALLS = (HopperWall, StlWall, DieTableWall, ShoeWall, DrumWall)


class BoxRegion(Strict):
    kind: Literal["box"]
    lo: Vec3
    hi: Vec3

    @model_validator(mode="after")
    def _order(self):
        if any(a >= b for a, b in zip(self.lo, self.hi)):
            raise ValueError("lo must be below hi in every coordinate")
        return self

    @property
    def volume(self) -> float:
        return math.prod(b - a for a, b in zip(self.lo, self.hi))

    def bounds(self) -> tuple[Vec3, Vec3]:
        return self.lo, self.hi


class CylinderRegion(Strict):
    """Vertical (z) cylinder region."""

    kind: Literal["cylinder"]
    center: Vec2
    radius: PositiveFloat
    z_min: float
    z_max: float

    @model_validator(mode="after")
    def _order(self):
        if self.z_min >= self.z_max:
            raise ValueError("z_min must be below z_max")
        return self

    @property
    def volume(self) -> float:
        return math.pi * self.radius**2 * (self.z_max - self.z_min)

    def bounds(self) -> tuple[Vec3, Vec3]:
        cx, cy = self.center
        r = self.radius
        return (cx - r, cy - r, self.z_min), (cx + r, cy + r, self.z_max)


Region = Annotated[Union[BoxRegion, CylinderRegion], Field(discriminator="kind")]


# ------------------------------------------------------------------ stages
class FillStage(Strict):
    """Insert particles (a number or a total mass) into a region, once, seeded."""

    kind: Literal["fill"]
    region: Region
    count: Annotated[int, Field(gt=0)] | None = None
    mass: PositiveFloat | None = None  # kg
    velocity: Vec3 = (0.0, 0.0, 0.0)  # m/s
    seed: Annotated[int, Field(ge=1)] | None = None  # defaults to numerics.seed

    @model_validator(mode="after")
    def _one_target(self):
        if (self.count is None) == (self.mass is None):
            raise ValueError("give exactly one of count or mass")
        return self


class PlacedParticle(Strict):
    position: Vec3  # m
    radius: PositiveFloat  # m
    velocity: Vec3 = (0.0, 0.0, 0.0)  # m/s
    omega: Vec3 = (0.0, 0.0, 0.0)  # rad/s


class PlaceStage(Strict):
    """Put particles at given positions with given velocities (impact benchmarks).

    Atom ids are 1, 2, ... in the order listed, in both engines.
    """

    kind: Literal["place"]
    particles: tuple[PlacedParticle, ...] = Field(min_length=1, max_length=1000)


class LoadStage(Strict):
    """Start from a particle bed: the last frame of a LIGGGHTS text dump (id, radius, x, y, z,
    optionally vx.. and omegax..), path relative to the case file.  All particles get the
    scene's particle material; contact history starts empty in both engines."""

    kind: Literal["load"]
    file: str


class SaveStage(Strict):
    """Write the current particles to ``<name>.dump`` in the run directory (default
    ``bed.dump``: a bed to load later; another name keeps a second state, e.g. the end)."""

    kind: Literal["save"]
    name: Name = "bed"


class SettleStage(Strict):
    """Run until the translational kinetic energy drops below a threshold."""

    kind: Literal["settle"]
    ke_threshold: PositiveFloat  # J
    max_time: PositiveFloat  # s, cap
    check_interval: PositiveFloat = 0.01  # s between checks


class OpenStage(Strict):
    """Remove walls (the orifice plug)."""

    kind: Literal["open"]
    remove: tuple[Name, ...]


class DischargeStage(Strict):
    """Run for a time, or until a mass has left through the outlet (capped by max_time)."""

    kind: Literal["discharge"]
    duration: PositiveFloat | None = None  # s
    until_mass: PositiveFloat | None = None  # kg
    max_time: PositiveFloat | None = None  # s, cap for until_mass
    check_interval: PositiveFloat = 0.01  # s

    @model_validator(mode="after")
    def _target(self):
        if (self.duration is None) == (self.until_mass is None):
            raise ValueError("give exactly one of duration or until_mass")
        if self.until_mass is not None and self.max_time is None:
            raise ValueError("until_mass needs max_time as a cap")
        return self


class RunStage(Strict):
    """Plain integration for a time (e.g. let particles fall after the fill)."""

    kind: Literal["run"]
    duration: PositiveFloat  # s


class MoveStage(Strict):
    """Translate a mesh wall at a constant velocity for a time, then stop it there.

    LIGGGHTS: ``fix move/mesh ... linear vx vy vz``, ``run``, ``unfix``; the
    reference solver moves the same triangles the same way.  The wall's velocity
    enters its contacts (a moving wall drags and pushes particles).
    """

    kind: Literal["move"]
    wall: Name
    velocity: MotionVec3  # m/s
    duration: PositiveFloat  # s


class WiggleStage(Strict):
    """Shake a mesh wall to and fro along a line for a time, then stop it where it got to.

    LIGGGHTS: ``fix move/mesh ... wiggle amplitude Ax Ay Az period T``, ``run``,
    ``unfix``; the reference solver moves the same triangles the same way.  The
    wall moves at ``A omega cos(omega t)`` (``omega = 2 pi / period``, ``t`` from the
    stage's start: it starts at full speed from where it is, and swings about
    ``A sin(omega t)``, within a step's displacement: both engines move it step by
    step); that velocity enters its contacts.
    """

    kind: Literal["wiggle"]
    wall: Name
    amplitude: MotionVec3  # m
    period: PositiveFloat  # s per cycle
    duration: PositiveFloat  # s

    @property
    def omega(self) -> float:
        return 2.0 * math.pi / self.period

    def peak_acceleration(self) -> float:
        """A omega^2 (m/s^2): the shaker's largest acceleration."""
        return math.sqrt(sum(a * a for a in self.amplitude)) * self.omega ** 2


class _TurnStage(Strict):
    """A stage that turns a mesh wall about a line (rotate, riggle)."""

    wall: Name
    period: PositiveFloat  # s per turn, or per cycle
    duration: PositiveFloat  # s
    origin: Vec3 | None = None  # m, a point on the axis
    axis: Vec3 | None = None

    @field_validator("axis")
    @classmethod
    def _nonzero(cls, v):
        if v is not None and not any(v):
            raise ValueError("must not be the zero vector")
        return v


class RotateStage(_TurnStage):
    """Turn a mesh wall at a constant rate for a time, then stop it where it got to.

    LIGGGHTS: ``fix move/mesh ... rotate origin .. axis .. period ..``, ``run``,
    ``unfix``; the reference solver turns the same triangles the same way.  One
    turn every ``period`` seconds, right-handed about ``axis`` (reverse the axis to
    turn the other way), about the line through ``origin``.  For a drum wall both
    default to the drum's own axis.  The wall's velocity (omega x r) enters its
    contacts.
    """

    kind: Literal["rotate"]

    @property
    def rpm(self) -> float:
        return 60.0 / self.period


class RiggleStage(_TurnStage):
    """Swing a mesh wall to and fro about a line for a time, then stop it where it got to.

    LIGGGHTS: ``fix move/mesh ... riggle origin .. axis .. period T amplitude A``
    (``A`` in degrees), ``run``, ``unfix``.  The wall turns at ``alpha omega
    cos(omega t)`` (``alpha`` the amplitude in rad, ``omega = 2 pi / period``):
    from where it is, at full speed, about ``alpha sin(omega t)`` either way.
    Origin and axis as a rotate stage's (a drum's own by default).
    """

    kind: Literal["riggle"]
    amplitude_deg: float = Field(gt=0.0, le=180.0)  # degrees either way


Stage = Annotated[
    Union[FillStage, PlaceStage, LoadStage, SaveStage, SettleStage, OpenStage, DischargeStage,
          RunStage, MoveStage, WiggleStage, RotateStage, RiggleStage],
    Field(discriminator="kind"),
]

#: m/s^2, for a shaker's peak acceleration in g
STANDARD_GRAVITY = 9.80665

#: stages that move a mesh wall (one fix move/mesh each, run, unfix)
MOTION_STAGES = (MoveStage, WiggleStage, RotateStage, RiggleStage)


class Outlet(Strict):
    """Horizontal counting plane; particles crossing it downward are counted and deleted."""

    z: float


class Measure(Strict):
    thermo_interval: PositiveFloat  # s
    outlet: Outlet | None = None
    dump_interval: PositiveFloat | None = None  # s; None = no particle dumps
    # Every this many steps, a text dump (trace.dump) of id, x, v, f, omega for all
    # particles at full double precision: per-step comparisons of the engines.
    trace_every: Annotated[int, Field(ge=1)] | None = None


class Numerics(Strict):
    timestep: PositiveFloat | None = None  # s
    timestep_rayleigh_fraction: Annotated[float, Field(gt=0, le=1.0)] | None = None
    skin: PositiveFloat | None = None  # m; default: the largest particle radius
    seed: Annotated[int, Field(ge=1)] = 12345
    # The reference solver stops when an overlap exceeds this fraction of the
    # smaller radius (a blow-up detector; LIGGGHTS has none).
    max_overlap: Annotated[float, Field(gt=0, le=0.5)] = 0.1

    @model_validator(mode="after")
    def _one(self):
        if (self.timestep is None) == (self.timestep_rayleigh_fraction is None):
            raise ValueError("give exactly one of timestep or timestep_rayleigh_fraction")
        return self


class Domain(Strict):
    lo: Vec3
    hi: Vec3
    gravity: Vec3 = (0.0, 0.0, -9.81)  # m/s^2

    @model_validator(mode="after")
    def _order(self):
        if any(a >= b for a, b in zip(self.lo, self.hi)):
            raise ValueError("lo must be below hi in every coordinate")
        return self


class Scene(Strict):
    """A validated, immutable scene.  Build with :func:`load_scene`."""

    name: Name
    description: str = ""
    domain: Domain
    materials: dict[Name, Material]
    contacts: tuple[Contact, ...]
    particles: Particles
    walls: tuple[Wall, ...] = ()
    stages: tuple[Stage, ...]
    measure: Measure
    numerics: Numerics
    # Directory of the case file, so STL paths resolve; excluded from the hash.
    source_dir: str = Field(default=".", exclude=True)

    # ---- derived quantities -------------------------------------------
    @property
    def particle_material(self) -> Material:
        return self.materials[self.particles.material]

    def material_order(self) -> list[str]:
        """Materials in atom-type order: the particle material is type 1, then walls."""
        order = [self.particles.material]
        for w in self.walls:
            if w.material not in order:
                order.append(w.material)
        return order

    def contact(self, a: str, b: str) -> Contact | None:
        for c in self.contacts:
            if set(c.materials) == {a, b} and (a != b or c.materials[0] == c.materials[1]):
                return c
        return None

    @property
    def rolling_friction(self) -> bool:
        return any(c.rolling_friction for c in self.contacts)

    @property
    def cohesion(self) -> bool:
        return any(c.cohesion_energy_density for c in self.contacts)

    @property
    def min_radius(self) -> float:
        """Smallest particle radius (m) of any stage: inserted classes and placed particles."""
        placed = [p.radius for s in self.stages if isinstance(s, PlaceStage) for p in s.particles]
        return min([self.particles.min_radius, *placed])

    @property
    def max_radius(self) -> float:
        placed = [p.radius for s in self.stages if isinstance(s, PlaceStage) for p in s.particles]
        return max([self.particles.max_radius, *placed])

    def rayleigh_time(self) -> float:
        """Rayleigh time (s) of the smallest particle, as fix check/timestep/gran defines it."""
        m = self.particle_material
        r = self.min_radius
        return math.pi * r * math.sqrt(m.density / m.shear_modulus) / (0.1631 * m.poisson_ratio + 0.8766)

    def max_impact_speed(self) -> float:
        """Upper estimate (m/s) of collision speed: free fall over the domain height plus fill speed."""
        g = math.sqrt(sum(x * x for x in self.domain.gravity))
        h = self.domain.hi[2] - self.domain.lo[2]
        speeds = [math.sqrt(sum(x * x for x in s.velocity)) for s in self.stages
                  if isinstance(s, FillStage)]
        speeds += [math.sqrt(sum(x * x for x in p.velocity)) for s in self.stages
                   if isinstance(s, PlaceStage) for p in s.particles]
        v_fill = 2 * max(speeds, default=0.0)  # two bodies approaching head-on
        return math.sqrt(2 * g * h) + v_fill

    def _smallest_pair(self, speed: float | None) -> tuple[float, float, float, float]:
        """(E* Pa, R* m, m* kg, speed m/s) of two smallest particles colliding at ``speed``."""
        m = self.particle_material
        r = self.min_radius
        mass = m.density * 4.0 / 3.0 * math.pi * r**3
        yeff = effective_modulus(m.youngs_modulus, m.poisson_ratio, m.youngs_modulus, m.poisson_ratio)
        v = speed if speed is not None else self.max_impact_speed()
        return yeff, r / 2, mass / 2, v

    def hertz_time(self, speed: float | None = None) -> float:
        """Hertz contact time (s) of two smallest particles at ``speed``, as check/timestep/gran."""
        yeff, reff, meff, v = self._smallest_pair(speed)
        if v <= 0:  # nothing moves (no gravity, no initial speed): no impact to resolve
            return math.inf
        return 2.87 * (meff**2 / (reff * yeff**2 * v)) ** 0.2

    def hertz_overlap(self, speed: float | None = None) -> float:
        """Hertz maximum overlap (m) of two smallest particles colliding at ``speed`` (m/s)."""
        from .hertz import hertz_impact

        pair = self._smallest_pair(speed)
        if pair[3] <= 0:
            return 0.0
        return hertz_impact(*pair)["max_overlap_m"]

    def coarse_on_fine_overlap(self, speed: float | None = None) -> float:
        """Hertz maximum overlap (m) of the largest particle landing at ``speed`` on the smallest
        one held by the bed beneath it (effective mass = the large one's; 0 unless the radii
        differ by 2x or more: then this, not a pair of smallest particles, is the worst case)."""
        from .hertz import hertz_impact

        rs, rl = self.min_radius, self.max_radius
        v = speed if speed is not None else self.max_impact_speed()
        if rl < 2 * rs or v <= 0:
            return 0.0
        m = self.particle_material
        yeff = effective_modulus(m.youngs_modulus, m.poisson_ratio, m.youngs_modulus, m.poisson_ratio)
        mass = m.density * 4.0 / 3.0 * math.pi * rl**3
        return hertz_impact(yeff, rs * rl / (rs + rl), mass, v)["max_overlap_m"]

    def cohesion_overlaps(self) -> list[tuple[int, float]]:
        """(contact index, overlap / smaller radius) at which SJKR cohesion holds a contact at
        rest against its Hertz repulsion, for each contact that sets cohesion_energy_density.

        For a small overlap d the contact circle's area is ``2 pi R* d`` (sphere-sphere and
        sphere-wall alike: cohesion_model_sjkr.h's areas to first order), so ``ced 2 pi R* d =
        4/3 E* sqrt(R*) d^1.5`` gives ``d / R* = (3 pi ced / (2 E*))^2``, whatever the size.
        Against the smaller radius: x 1 on a wall (R* = r), x r_l/(r_s + r_l) for a pair (the
        coarse-fine pair is the worst; 1/2 for equal beads)."""
        rs, rl = self.min_radius, self.max_radius
        out = []
        for i, c in enumerate(self.contacts):
            if not c.cohesion_energy_density:
                continue
            a, b = (self.materials[m] for m in c.materials)
            estar = effective_modulus(a.youngs_modulus, a.poisson_ratio, b.youngs_modulus, b.poisson_ratio)
            k2 = (3 * math.pi * c.cohesion_energy_density / (2 * estar)) ** 2
            pair = c.materials[0] == c.materials[1] == self.particles.material
            out.append((i, k2 * (rl / (rs + rl) if pair else 1.0)))
        return out

    @property
    def timestep(self) -> float:
        n = self.numerics
        if n.timestep is not None:
            return n.timestep
        return n.timestep_rayleigh_fraction * self.rayleigh_time()

    @property
    def skin(self) -> float:
        return self.numerics.skin if self.numerics.skin is not None else self.max_radius

    def steps(self, seconds: float) -> int:
        """Number of whole time steps covering ``seconds`` (at least 1)."""
        return max(1, int(round(seconds / self.timestep)))

    def planned_steps(self) -> int:
        """Time steps the stages take at most (settle and until_mass loops at their caps)."""
        total = 0
        for s in self.stages:
            if isinstance(s, FillStage):
                total += 1  # the insertion step
            elif isinstance(s, (RunStage, *MOTION_STAGES)) or (isinstance(s, DischargeStage)
                                                          and s.duration is not None):
                total += self.steps(s.duration)
            elif isinstance(s, (SettleStage, DischargeStage)):
                total += self.steps(s.check_interval) * max(1, math.ceil(s.max_time / s.check_interval))
        return total

    def stage_names(self) -> list[str]:
        """Stage labels used by both engines: the kind, numbered only when repeated."""
        kinds = [s.kind for s in self.stages]
        names, seen = [], {}
        for k in kinds:
            seen[k] = seen.get(k, 0) + 1
            names.append(k if kinds.count(k) == 1 else f"{k}_{seen[k]}")
        return names

    def wall(self, name: str):
        for w in self.walls:
            if w.name == name:
                return w
        raise KeyError(name)

    def resolved(self) -> dict:
        """Canonical, fully resolved description (what the run hash covers)."""
        d = self.model_dump(mode="json")
        # cohesion came after the first runs: unset, it stays out, so the scenes of before
        # keep their hash and their finished runs are still found (and skipped)
        for c in d["contacts"]:
            if c["cohesion_energy_density"] is None:
                del c["cohesion_energy_density"]
        # so did the walls' motions (shear, spin): a wall at rest hashes as before
        for w in d["walls"]:
            for key in ("shear", "spin"):
                if key in w and w[key] is None:
                    del w[key]
        radii, fractions, basis = self.particles.classes()
        d["resolved"] = {
            "timestep": self.timestep,
            "rayleigh_time": self.rayleigh_time(),
            "skin": self.skin,
            "particle_classes": {"radii": radii, "fractions": fractions, "basis": basis},
            "material_order": self.material_order(),
            "stl_sha256": {w.name: _sha256(self.stl_path(w)) for w in self.walls
                           if isinstance(w, StlWall)},
            "bed_sha256": [_sha256(self.bed_path(s)) for s in self.stages if isinstance(s, LoadStage)],
        }
        return d

    def bed_path(self, stage: "LoadStage") -> Path:
        return (Path(self.source_dir) / stage.file).resolve()

    def stl_path(self, wall: StlWall) -> Path:
        return (Path(self.source_dir) / wall.file).resolve()

    def case_hash(self, extra: dict | None = None) -> str:
        payload = {"scene": self.resolved(), "engine": extra or {}}
        text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def features(self) -> dict[str, str]:
        """What the scene models and why, for ``lgh check``."""
        f = {}
        f["contact"] = "Hertz normal + tangential history (always)"
        mus = sorted({c.friction for c in self.contacts})
        if max(mus) == 0:
            f["friction"] = ("off: every contact has friction = 0; LIGGGHTS still evaluates the "
                             "tangential history (and caps it to zero); the reference solver's pair "
                             "and wall kernels skip it in run steps, with the same forces"
                             + (" (not here: rolling friction needs the spins)" if self.rolling_friction
                                else ""))
        else:
            f["friction"] = "Coulomb, mu = " + ", ".join(f"{c.friction:g} ({'-'.join(c.materials)})"
                                                         for c in self.contacts)
        elastic = all(c.restitution == 1.0 for c in self.contacts)
        f["damping"] = ("off: every restitution is 1 (elastic)" if elastic
                        else "viscous, from restitution " + ", ".join(f"{c.restitution:g}" for c in self.contacts))
        if self.rolling_friction:
            f["rolling friction"] = "cdt: set for " + ", ".join(
                "-".join(c.materials) for c in self.contacts if c.rolling_friction)
        else:
            f["rolling friction"] = "off: no contact sets rolling_friction"
        meshes = [w.name for w in self.walls if isinstance(w, MESH_WALLS)]
        f["mesh walls"] = ("on: " + ", ".join(meshes)) if meshes else "off: no mesh wall"
        motions = {}  # (wall, kind) -> rates
        for s in self.stages:
            if isinstance(s, MOTION_STAGES):
                rate = None  # a move's velocity is in the deck
                if isinstance(s, WiggleStage):
                    rate = f"{1 / s.period:.4g} Hz, {s.peak_acceleration() / STANDARD_GRAVITY:.3g} g"
                elif isinstance(s, RotateStage):
                    rate = f"{s.rpm:.4g} rpm"
                elif isinstance(s, RiggleStage):
                    rate = f"{s.amplitude_deg:g} deg at {1 / s.period:.4g} Hz"
                rates = motions.setdefault((s.wall, s.kind), [])
                if rate and rate not in rates:
                    rates.append(rate)
        order = ["move", "wiggle", "rotate", "riggle"]
        on = [f"{w} (fix move/mesh {'linear' if k == 'move' else k}{': ' + ', '.join(r) if r else ''})"
              for (w, k), r in sorted(motions.items(), key=lambda e: (order.index(e[0][1]), e[0][0]))]
        prims = [w for w in self.walls if isinstance(w, (PlaneWall, CylinderWall))]
        for w in prims:
            if getattr(w, "spin", None) is not None:
                on.append(f"{w.name} (fix wall/gran shear: spinning at {w.spin:g} rad/s)")
            elif w.shear is not None:
                on.append(f"{w.name} (fix wall/gran shear: sliding at {w.shear.speed:g} m/s along {w.shear.axis})")
        f["moving walls"] = ("on: " + ", ".join(on)) if on else ("off: no move, wiggle, rotate or riggle stage, "
                                                                 "no primitive wall's shear or spin")
        f["primitive walls"] = ("on: " + ", ".join(w.name for w in prims)) if prims else "off: no plane or cylinder wall"
        g = math.sqrt(sum(x * x for x in self.domain.gravity))
        f["gravity"] = f"{g:g} m/s^2" if g else "off: domain.gravity is zero"
        if self.cohesion:
            rest = dict(self.cohesion_overlaps())
            f["cohesion"] = "sjkr: " + ", ".join(
                f"{c.cohesion_energy_density:g} J/m^3 ({'-'.join(c.materials)}; at rest ~{rest[i]:.2%} overlap)"
                for i, c in enumerate(self.contacts) if c.cohesion_energy_density)
        else:
            f["cohesion"] = "off: no contact sets cohesion_energy_density"
        f["outlet"] = (f"counting plane at z = {self.measure.outlet.z:g} m"
                       if self.measure.outlet else "none: no discharge measured")
        return f

    # ---- cross-field physics checks --------------------------------------
    @model_validator(mode="after")
    def _physics(self):
        problems: list[str] = []
        names = [self.name, *self.materials, *(w.name for w in self.walls)]
        for n in names:
            if n.lower() in RESERVED_NAMES:
                problems.append(f"name '{n}' is a LIGGGHTS command word; choose another name")
        wall_names = [w.name for w in self.walls]
        if len(set(wall_names)) != len(wall_names):
            problems.append("walls: names must be unique")
        if self.particles.material not in self.materials:
            problems.append(f"particles.material: unknown material '{self.particles.material}'")
        for i, w in enumerate(self.walls):
            if w.material not in self.materials:
                problems.append(f"walls[{i}].material: unknown material '{w.material}'")
        for i, c in enumerate(self.contacts):
            for m in c.materials:
                if m not in self.materials:
                    problems.append(f"contacts[{i}].materials: unknown material '{m}'")
        seen = set()
        for i, c in enumerate(self.contacts):
            key = frozenset(c.materials)
            if key in seen:
                problems.append(f"contacts[{i}]: pair {c.materials} given twice")
            seen.add(key)
        if problems:
            raise ValueError("; ".join(problems))
        pm = self.particles.material
        needed = [(pm, pm)] + [(pm, w.material) for w in self.walls]
        for a, b in needed:
            if self.contact(a, b) is None:
                problems.append(f"contacts: no entry for the pair ({a}, {b}), which the scene needs")
        # Stages
        if not self.stages or not isinstance(self.stages[0], (FillStage, PlaceStage, LoadStage)):
            problems.append("stages[0]: the first stage must be a fill, a place or a load")
        for i, s in enumerate(self.stages[1:], start=1):
            if isinstance(s, (PlaceStage, LoadStage)):
                problems.append(f"stages[{i}]: a {s.kind} stage can only be the first stage")
        for i, s in enumerate(self.stages):
            if isinstance(s, LoadStage):
                bed = self.bed_path(s)
                if not bed.is_file():
                    problems.append(f"stages[{i}].file: no such file {bed}")
                    continue
                try:
                    from .bed import read_bed

                    b = read_bed(bed)
                except (ValueError, OSError) as err:
                    problems.append(f"stages[{i}].file: {err}")
                    continue
                lo_ok = (b.x - b.radius[:, None] >= self.domain.lo).all()
                hi_ok = (b.x + b.radius[:, None] <= self.domain.hi).all()
                if not (lo_ok and hi_ok):
                    problems.append(f"stages[{i}].file: bed particles lie outside the domain")
                from .bed import worst_overlap

                frac, a, c = worst_overlap(b.x, b.radius)
                if frac > self.numerics.max_overlap:
                    problems.append(
                        f"stages[{i}].file: bed particles {a + 1} and {c + 1} (in id order) overlap by "
                        f"{frac:.0%} of the smaller radius, above numerics.max_overlap "
                        f"({self.numerics.max_overlap:.0%}): separate them or settle the bed with "
                        "these radii first (or raise numerics.max_overlap)")
        for i, s in enumerate(self.stages):
            if isinstance(s, OpenStage):
                n_mesh = sum(isinstance(w, MESH_WALLS) for w in self.walls)
                for n in s.remove:
                    if n not in wall_names:
                        problems.append(f"stages[{i}].remove: no wall named '{n}'")
                    elif n_mesh > 1 and isinstance(self.wall(n), MESH_WALLS):
                        problems.append(f"stages[{i}].remove: '{n}' is one of {n_mesh} mesh walls; "
                                        "LIGGGHTS 3.8 holds them in one fix wall/gran, so one cannot "
                                        "be removed alone")
            if isinstance(s, MoveStage):
                problems += self._move_problems(i, s)
            if isinstance(s, WiggleStage):
                problems += self._wiggle_problems(i, s)
            if isinstance(s, _TurnStage):
                problems += self._turn_problems(i, s)
            if isinstance(s, DischargeStage) and self.measure.outlet is None:
                problems.append(f"stages[{i}]: a discharge stage needs measure.outlet")
            if isinstance(s, PlaceStage):
                for j, p in enumerate(s.particles):
                    if any(x - p.radius < a or x + p.radius > b
                           for x, a, b in zip(p.position, self.domain.lo, self.domain.hi)):
                        problems.append(f"stages[{i}].particles[{j}]: particle must lie inside the domain")
                for j, p in enumerate(s.particles):
                    for k2 in range(j):
                        q = s.particles[k2]
                        d = math.dist(p.position, q.position)
                        if d < p.radius + q.radius:
                            problems.append(f"stages[{i}].particles[{j}]: overlaps particle {k2} "
                                            "at the start; place them apart")
            if isinstance(s, FillStage):
                lo, hi = s.region.bounds()
                if any(a < d for a, d in zip(lo, self.domain.lo)) or any(
                        b > d for b, d in zip(hi, self.domain.hi)):
                    problems.append(f"stages[{i}].region: insertion region must lie inside the domain")
                for w in self.walls:
                    if isinstance(w, DrumWall):
                        # a box whose corners are all inside is inside (a drum is convex);
                        # one that meets the drum's bounding box otherwise reaches through it
                        blo, bhi = self.wall_bounds(w)
                        meets = all(a < d and c < b for a, b, c, d in zip(lo, hi, blo, bhi))
                        if meets and not all(self._in_drum(w, c)
                                             for c in itertools.product(*zip(lo, hi))):
                            problems.append(
                                f"stages[{i}].region: reaches through the wall of the closed drum "
                                f"'{w.name}'; keep the insertion region inside it (within "
                                f"{w.radius - self.max_radius:g} m of its axis and its caps)")
                solid = self._fill_solid_volume(s)
                frac = solid / s.region.volume
                if frac > 0.40:
                    problems.append(
                        f"stages[{i}]: fill needs a solid fraction of {frac:.2f} in its region; "
                        "random insertion fails above 0.40: enlarge the region or insert less")
        if self.measure.outlet is not None:
            z = self.measure.outlet.z
            if not self.domain.lo[2] < z < self.domain.hi[2]:
                problems.append("measure.outlet.z: must lie inside the domain")
        # Orifice against the largest particle.
        dmax = 2 * self.max_radius
        for i, w in enumerate(self.walls):
            if isinstance(w, HopperWall):
                if w.orifice_diameter <= 2 * dmax:
                    problems.append(
                        f"walls[{i}].orifice_diameter: {w.orifice_diameter:g} m is at most 2 particle "
                        f"diameters ({dmax:g} m): it will clog; use at least 5 diameters")
                elif w.orifice_diameter < 5 * dmax:
                    warnings.warn(
                        f"walls[{i}].orifice_diameter: only {w.orifice_diameter / dmax:.1f} particle "
                        "diameters: intermittent clogging is likely (Beverloo needs >= 6)",
                        stacklevel=2)
                top = w.z_orifice + w.cone_height + w.barrel_height
                r = w.barrel_diameter / 2
                cx, cy = w.center
                if (w.z_orifice < self.domain.lo[2] or top > self.domain.hi[2]
                        or cx - r < self.domain.lo[0] or cx + r > self.domain.hi[0]
                        or cy - r < self.domain.lo[1] or cy + r > self.domain.hi[1]):
                    problems.append(f"walls[{i}]: hopper does not fit inside the domain")
            if isinstance(w, StlWall) and not self.stl_path(w).is_file():
                problems.append(f"walls[{i}].file: no such file {self.stl_path(w)}")
            if isinstance(w, (DieTableWall, ShoeWall, DrumWall)):
                lo, hi = self.wall_bounds(w)
                if any(a < d for a, d in zip(lo, self.domain.lo)) or any(
                        b > d for b, d in zip(hi, self.domain.hi)):
                    problems.append(f"walls[{i}]: {w.kind} does not fit inside the domain "
                                    "(LIGGGHTS deletes mesh elements outside it)")
        # Time step against Rayleigh and Hertz times.
        dt, tr = self.timestep, self.rayleigh_time()
        th = self.hertz_time()
        if dt > 0.8 * tr:
            problems.append(
                f"numerics: time step {dt:.3g} s is {dt / tr:.2f} of the Rayleigh time {tr:.3g} s; "
                "above 0.8 the integration is unstable: use at most 0.3")
        elif dt > th / 5:
            problems.append(
                f"numerics: time step {dt:.3g} s resolves a Hertz contact ({th:.3g} s at "
                f"{self.max_impact_speed():.2g} m/s) in fewer than 5 steps: reduce it")
        elif dt > 0.3 * tr:
            warnings.warn(f"numerics: time step is {dt / tr:.2f} of the Rayleigh time (0.1-0.3 is usual)",
                          stacklevel=2)
        d_over_r = self.hertz_overlap() / self.min_radius
        if d_over_r > self.numerics.max_overlap:
            problems.append(
                f"numerics.max_overlap: a Hertz impact at {self.max_impact_speed():.2g} m/s overlaps "
                f"{d_over_r:.1%} of the smallest radius, above the limit {self.numerics.max_overlap:.0%}: "
                "raise youngs_modulus or numerics.max_overlap")
        for i, frac in self.cohesion_overlaps():
            if frac > self.numerics.max_overlap:
                c = self.contacts[i]
                problems.append(
                    f"contacts[{i}].cohesion_energy_density: {c.cohesion_energy_density:g} J/m^3 holds a "
                    f"{'-'.join(c.materials)} contact at rest at an overlap of "
                    f"{f'about {frac:.0%}' if frac <= 0.5 else 'over half'} of the "
                    f"smaller radius (SJKR against Hertz), above numerics.max_overlap "
                    f"({self.numerics.max_overlap:.0%}): lower it or raise youngs_modulus")
        # Coarse on fine (polydisperse beds): the estimate is an upper bound (a fall over the
        # whole domain height onto a fine particle that cannot give way), so beyond max_overlap
        # it only warns (the reference solver stops if it happens; LIGGGHTS runs on silently);
        # beyond half the small radius the spheres would interpenetrate and it refuses.
        d_cf = self.coarse_on_fine_overlap() / self.min_radius
        what = (f"a particle of r = {self.max_radius:g} m landing at {self.max_impact_speed():.2g} m/s "
                f"on one of r = {self.min_radius:g} m held by the bed overlaps {d_cf:.1%} of the small radius")
        if d_cf > max(0.5, self.numerics.max_overlap):
            problems.append(f"numerics.max_overlap: {what}, beyond half of it: raise youngs_modulus, "
                            "narrow the size range or lower the drop height")
        elif d_cf > self.numerics.max_overlap:
            warnings.warn(f"numerics.max_overlap: {what} (upper bound), above the limit "
                          f"{self.numerics.max_overlap:.0%}: the reference solver may stop on it", stacklevel=2)
        if self.measure.thermo_interval < dt:
            problems.append("measure.thermo_interval: shorter than the time step")
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def wall_bounds(self, w) -> tuple[Vec3, Vec3]:
        """Bounding box (m) of a die_table, shoe or drum wall where the scene file puts it."""
        if isinstance(w, DrumWall):
            half = [w.length / 2 if a == w.axis else w.radius for a in "xyz"]
            return (tuple(c - h for c, h in zip(w.center, half)),
                    tuple(c + h for c, h in zip(w.center, half)))
        if isinstance(w, DieTableWall):
            return (w.lo[0], w.lo[1], w.z - w.die_depth), (w.hi[0], w.hi[1], w.z)
        return (w.lo[0], w.lo[1], w.z_bottom), (w.hi[0], w.hi[1], w.z_bottom + w.height)

    def wall_offset(self, name: str, upto: int | None = None) -> Vec3:
        """Displacement (m) of wall ``name`` by the move and wiggle stages before stage
        ``upto`` (all stages when None): velocity x the stage's whole steps x time step;
        a wiggle's ``A sin(omega t)`` at its end (within ``A omega dt``)."""
        d = [0.0, 0.0, 0.0]
        for s in self.stages[:upto]:
            if isinstance(s, (MoveStage, WiggleStage)) and s.wall == name:
                t = self.steps(s.duration) * self.timestep
                move = ([v * t for v in s.velocity] if isinstance(s, MoveStage)
                        else [a * math.sin(s.omega * t) for a in s.amplitude])
                d = [a + m for a, m in zip(d, move)]
        return tuple(d)

    def _moved_wall(self, i: int, s, verb: str):
        """The mesh wall that move or rotate stage ``i`` moves, and its problem (None or a
        one-line reason: no such wall, not a mesh, removed before)."""
        where = f"stages[{i}].wall"
        try:
            w = self.wall(s.wall)
        except KeyError:
            return None, f"{where}: no wall named '{s.wall}'"
        if not isinstance(w, MESH_WALLS):
            return None, (f"{where}: '{s.wall}' is a {w.kind} wall; only mesh walls (hopper, stl, "
                          f"die_table, shoe, drum) can {verb} (LIGGGHTS fix move/mesh)")
        for j, o in enumerate(self.stages[:i]):
            if isinstance(o, OpenStage) and s.wall in o.remove:
                return None, f"{where}: '{s.wall}' was removed by stages[{j}]"
        return w, None

    def _move_problems(self, i: int, s: "MoveStage") -> list[str]:
        w, why = self._moved_wall(i, s, "move")
        if why:
            return [why]
        problems = []
        speed = math.sqrt(sum(v * v for v in s.velocity))
        if speed * self.timestep > 0.1 * self.skin:
            problems.append(f"stages[{i}].velocity: {speed:g} m/s moves the wall more than a tenth "
                            f"of the skin ({self.skin:g} m) per time step; slow it or reduce the step")
        if isinstance(w, (DieTableWall, ShoeWall)):
            off = self.wall_offset(s.wall, i + 1)
            lo, hi = self.wall_bounds(w)
            if any(a + o < d for a, o, d in zip(lo, off, self.domain.lo)) or any(
                    b + o > d for b, o, d in zip(hi, off, self.domain.hi)):
                problems.append(f"stages[{i}]: moves '{s.wall}' out of the domain (LIGGGHTS deletes "
                                "mesh elements outside it)")
        return problems

    def _wiggle_problems(self, i: int, s: "WiggleStage") -> list[str]:
        w, why = self._moved_wall(i, s, "wiggle")
        if why:
            return [why]
        problems = []
        amp = math.sqrt(sum(a * a for a in s.amplitude))
        if amp * s.omega * self.timestep > 0.1 * self.skin:
            problems.append(f"stages[{i}].period: {s.period:g} s shakes the wall at up to "
                            f"{amp * s.omega:g} m/s, more than a tenth of the skin ({self.skin:g} m) "
                            "per time step; shake slower or reduce the step")
        tri = self._mesh_nodes(w)
        if tri is not None:
            # the nodes swing A sin(omega t) about where the stage finds them
            off = np.asarray(self.wall_offset(s.wall, i))
            reach = np.abs(np.asarray(s.amplitude, float))
            lo, hi = tri.min(axis=0) + off - reach, tri.max(axis=0) + off + reach
            problems += self._swept_out(i, s, lo, hi, "shaking")
        return problems

    def _mesh_nodes(self, w):
        """(n, 3) node positions (m) of mesh wall ``w`` as the scene file puts it, or None
        where its STL cannot be read (its own check reports that)."""
        from . import geometry

        try:
            return geometry.wall_triangles(self, w).reshape(-1, 3)
        except Exception:
            return None

    def _swept_out(self, i: int, s, lo, hi, verb: str) -> list[str]:
        """The problem of stage ``i`` moving its wall's nodes through the box ``lo``..``hi``
        (m) where that box leaves the domain."""
        if np.any(lo < self.domain.lo) or np.any(hi > self.domain.hi):
            return [f"stages[{i}]: {verb} '{s.wall}' sweeps its nodes out of the domain (the swept "
                    f"box is {np.round(lo, 6).tolist()} to {np.round(hi, 6).tolist()} m; LIGGGHTS "
                    "deletes mesh elements outside it)"]
        return []

    def _in_drum(self, w: "DrumWall", p) -> bool:
        """Whether a particle of the largest radius centred at ``p`` fits inside drum ``w``."""
        a = "xyz".index(w.axis)
        rel = [p[k] - w.center[k] for k in range(3)]
        r = self.max_radius
        radial = math.hypot(*(rel[k] for k in range(3) if k != a))
        return radial <= w.radius - r and abs(rel[a]) <= w.length / 2 - r

    def rotation(self, s: "_TurnStage") -> tuple[Vec3, Vec3]:
        """(origin m, axis) of rotate or riggle stage ``s``: its own, else its drum's (the
        axis as given: both engines make it a unit vector)."""
        w = self.wall(s.wall)
        origin = s.origin if s.origin is not None else (w.center if isinstance(w, DrumWall) else None)
        axis = s.axis if s.axis is not None else (w.axis_vector if isinstance(w, DrumWall) else None)
        if origin is None or axis is None:
            raise ValueError(f"{s.kind} stage of '{s.wall}': origin and axis are needed (only a drum "
                             "wall has its own)")
        return tuple(float(o) for o in origin), tuple(float(a) for a in axis)

    def _turn_problems(self, i: int, s: "_TurnStage") -> list[str]:
        w, why = self._moved_wall(i, s, "turn")
        if why:
            return [why]
        missing = [k for k in ("origin", "axis") if getattr(s, k) is None]
        if missing and not isinstance(w, DrumWall):
            return [f"stages[{i}].{missing[0]}: needed to turn a {w.kind} wall (only a drum wall "
                    "has its own axis)"]
        nodes = self._mesh_nodes(w)
        if nodes is None:
            return []
        origin, axis = self.rotation(s)
        axis = np.asarray(axis) / math.sqrt(sum(a * a for a in axis))
        rel = nodes - origin
        along = rel @ axis
        radial = rel - along[:, None] * axis
        r = np.sqrt((radial * radial).sum(axis=1))
        reach = float(max(r.max(), 0.0))
        problems = []
        omega = 2.0 * math.pi / s.period
        swing = math.radians(s.amplitude_deg) if isinstance(s, RiggleStage) else None
        rate = omega * swing if swing is not None else omega  # the largest rad/s
        if rate * reach * self.timestep > 0.1 * self.skin:
            problems.append(f"stages[{i}].period: {s.period:g} s turns the wall's farthest node "
                            f"({reach:g} m from the axis) more than a tenth of the skin "
                            f"({self.skin:g} m) per time step; turn slower or reduce the step")
        foot = origin + along[:, None] * axis
        if swing is None or swing >= math.pi:
            # every node sweeps a circle about the axis
            half = r[:, None] * np.sqrt(np.clip(1.0 - axis ** 2, 0.0, None))
            lo, hi = (foot - half).min(axis=0), (foot + half).max(axis=0)
        else:
            # an arc of +-swing: its nodes at 65 angles, and the most an arc bulges
            # between two of them
            e1 = np.where(r[:, None] > 0, radial / np.where(r > 0, r, 1.0)[:, None], 0.0)
            e2 = np.cross(axis, e1)
            angles = np.linspace(-swing, swing, 65)
            pts = (foot[None] + r[None, :, None] * (np.cos(angles)[:, None, None] * e1[None]
                                                    + np.sin(angles)[:, None, None] * e2[None]))
            bulge = reach * (1.0 - math.cos((angles[1] - angles[0]) / 2))
            lo, hi = pts.min(axis=(0, 1)) - bulge, pts.max(axis=(0, 1)) + bulge
        problems += self._swept_out(i, s, lo, hi, "turning" if swing is None else "swinging")
        return problems

    def _fill_solid_volume(self, s: FillStage) -> float:
        if s.count is not None:
            return s.count * self.particles.mean_volume()
        return s.mass / self.particle_material.density


def _sha256(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def _format_errors(path: str, err: ValidationError) -> str:
    lines = []
    for e in err.errors(include_url=False):
        loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith(("function-", "tagged-union")))
        # Discriminated unions put the tag in the location; keep it readable.
        msg = e["msg"].removeprefix("Value error, ")
        inp = e.get("input")
        got = ("" if isinstance(inp, dict) or e["type"] == "missing" or "got " in msg
               else f" (got {inp!r})")
        lines.append(f"{path}: {loc or '<scene>'}: {msg}{got}")
    # One line: the CLI prints exactly one line per failure.
    return "; ".join(lines)


def scene_from_dict(data: dict, source: str = "<dict>", source_dir: str = ".") -> Scene:
    """Validate a plain dict as a Scene; raise SceneError naming ``source``."""
    try:
        return Scene.model_validate({**data, "source_dir": source_dir})
    except ValidationError as err:
        raise SceneError(_format_errors(source, err)) from None


def load_scene(path: str | Path) -> Scene:
    """Read and validate a TOML case file.  Raises SceneError (nothing is written)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise SceneError(f"{p}: no such case file") from None
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"{p}: not valid TOML: {err}") from None
    if "source_dir" in data:
        raise SceneError(f"{p}: source_dir: Extra inputs are not permitted")
    return scene_from_dict(data, source=str(p), source_dir=str(p.parent.resolve()))
