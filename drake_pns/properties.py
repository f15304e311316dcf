"""Physical property sets of the paper (Table "Randomization range of physical properties"):
names, units, ranges, sampling from one seed, normalisation to the estimator's range, checks.

This is the one definition used by the scenes, the environments, the estimator and the CLI.
numpy only.

Decisions where the paper is silent or where Drake forces a choice (see docs/DESIGN.md):

- The property *vector* (what the task policy reads and the estimator predicts) holds the CoM
  offset as Cartesian (com_x, com_y) in the object frame, as the paper's figures do ("CoM in the
  y-direction"); it is *sampled* as the paper says, distance U[0, 0.7 r] and angle U[0, 2 pi].
- "0.7 x box width" would put the CoM outside the box; we read it as 0.7 x half-width.
- Restitution is sampled only over the range the training scene can realise (measured by
  ``pns check-physics``; Drake's discrete contact is dissipative, see docs/PHYSICS.md).
- Static and dynamic friction are sampled independently, as in the paper (mu_s < mu_d occurs).
"""

import math
from dataclasses import dataclass

import numpy as np

from drake_pns import layout


class PropertyError(ValueError):
    """A property value or name that the task does not accept."""


@dataclass(frozen=True)
class PropertySpec:
    name: str
    low: float
    high: float
    unit: str
    description: str


@dataclass(frozen=True)
class PropertySet:
    """The ordered property vector of one task."""

    task: str
    specs: tuple
    com_radius_max: float = 0.0  # max CoM distance from the geometric centre [m]; 0 if no CoM

    @property
    def names(self):
        return tuple(s.name for s in self.specs)

    @property
    def dim(self):
        return len(self.specs)

    @property
    def low(self):
        return np.array([s.low for s in self.specs])

    @property
    def high(self):
        return np.array([s.high for s in self.specs])

    def index(self, name):
        try:
            return self.names.index(name)
        except ValueError:
            raise PropertyError(
                f"unknown property {name!r} for task {self.task!r}; known: {', '.join(self.names)}"
            ) from None

    # -- sampling ----------------------------------------------------------------------------
    def sample(self, rng, n=None):
        """Draw property vectors, shape (dim,) or (n, dim), from the paper's distributions."""
        m = 1 if n is None else n
        out = rng.uniform(self.low, self.high, size=(m, self.dim))
        if self.com_radius_max > 0.0:
            dist = rng.uniform(0.0, self.com_radius_max, size=m)
            ang = rng.uniform(0.0, 2.0 * math.pi, size=m)
            out[:, self.index("com_x")] = dist * np.cos(ang)
            out[:, self.index("com_y")] = dist * np.sin(ang)
        return out[0] if n is None else out

    # -- normalisation: [low, high] <-> [-1, 1] (the estimator's Tanh range) -----------------
    def normalize(self, values):
        values = np.asarray(values, dtype=float)
        return 2.0 * (values - self.low) / (self.high - self.low) - 1.0

    def denormalize(self, normalized):
        normalized = np.asarray(normalized, dtype=float)
        return self.low + 0.5 * (normalized + 1.0) * (self.high - self.low)

    # -- checks ------------------------------------------------------------------------------
    def check(self, values, tol=1e-9):
        """Raise PropertyError naming the first value outside its range; returns the array."""
        values = np.asarray(values, dtype=float)
        if values.shape[-1] != self.dim:
            raise PropertyError(
                f"{self.task}: expected {self.dim} properties {self.names}, got shape {values.shape}"
            )
        if not np.all(np.isfinite(values)):
            raise PropertyError(f"{self.task}: non-finite property value in {values}")
        flat = values.reshape(-1, self.dim)
        for row in flat:
            for s, v in zip(self.specs, row):
                if not (s.low - tol <= v <= s.high + tol):
                    raise PropertyError(
                        f"{self.task}: property {s.name}={v:g} {s.unit} is outside its range "
                        f"[{s.low:g}, {s.high:g}] {s.unit}"
                    )
            if self.com_radius_max > 0.0:
                r = math.hypot(row[self.index("com_x")], row[self.index("com_y")])
                if r > self.com_radius_max + tol:
                    raise PropertyError(
                        f"{self.task}: CoM distance {r:g} m exceeds {self.com_radius_max:g} m"
                    )
        return values

    def from_mapping(self, mapping):
        """A property vector from {name: value}; every name required, unknown names rejected."""
        unknown = set(mapping) - set(self.names)
        if unknown:
            raise PropertyError(
                f"unknown property {sorted(unknown)[0]!r} for task {self.task!r}; "
                f"known: {', '.join(self.names)}"
            )
        missing = [n for n in self.names if n not in mapping]
        if missing:
            raise PropertyError(f"{self.task}: missing properties {missing}")
        return self.check(np.array([float(mapping[n]) for n in self.names]))

    def to_mapping(self, values):
        return {n: float(v) for n, v in zip(self.names, values)}

    def nominal(self):
        """Mid-range values (CoM at the centre): the defaults a reset restores."""
        v = 0.5 * (self.low + self.high)
        if self.com_radius_max > 0.0:
            v[self.index("com_x")] = 0.0
            v[self.index("com_y")] = 0.0
        return v


FRICTION_RANGE = (0.05, 0.3)
MASS_RANGE = (0.02, 0.5)  # [kg]

# The restitution range the task's training scene realises within 0.1 at the task's impact
# speeds, masses and impact phases (models/calibration/restitution.json; docs/PHYSICS.md):
# Striking's free puck at 1/168 s realises [0, 0.168] (sampled [0, 0.16]); Edge Pushing's
# planar 1/72 s scene [0, 0.04]. Drake's discrete contact does not reproduce a larger e
# reliably; `pns check-physics` re-measures the error over this range.
RESTITUTION_RANGES = {"striking": (0.0, 0.16), "edge_pushing": (0.0, 0.04)}


def _object_set(task, shape):
    """The property set of a task whose object is `shape` (layout.ObjectShape): the CoM lies
    within 0.7 x its half extent of the centre."""
    com_max = 0.7 * shape.half_extent
    return PropertySet(
        task=task,
        specs=(
            PropertySpec("static_friction", *FRICTION_RANGE, "-", "object-table static friction"),
            PropertySpec("dynamic_friction", *FRICTION_RANGE, "-", "object-table kinetic friction"),
            PropertySpec("restitution", *RESTITUTION_RANGES[task], "-", "pusher-object normal COR"),
            PropertySpec("mass", *MASS_RANGE, "kg", "object mass"),
            PropertySpec("com_x", -com_max, com_max, "m", "CoM offset along object x"),
            PropertySpec("com_y", -com_max, com_max, "m", "CoM offset along object y"),
        ),
        com_radius_max=com_max,
    )


STRIKING = _object_set("striking", layout.PUCK)
EDGE_PUSHING = _object_set("edge_pushing", layout.BOX)
CARTPOLE = PropertySet(
    task="cartpole",
    specs=(
        PropertySpec("cart_friction", 0.0, 1.0, "N s/m", "cart joint viscous friction"),
        PropertySpec("pole_friction", 0.0, 1.0, "N m s/rad", "pole joint viscous friction"),
        PropertySpec("cart_mass", 0.1, 10.0, "kg", "cart mass"),
        PropertySpec("pole_mass", 0.1, 10.0, "kg", "pole mass"),
    ),
)

PROPERTY_SETS = {"striking": STRIKING, "edge_pushing": EDGE_PUSHING, "cartpole": CARTPOLE}


def property_set(task):
    try:
        return PROPERTY_SETS[task]
    except KeyError:
        raise PropertyError(f"unknown task {task!r}; known: {', '.join(PROPERTY_SETS)}") from None
