"""Formation specs: named shapes that compute their slot offsets.

A formation is a set of slot offsets relative to the formation centre. Each kind
lays its slots out on a 2-D pattern ``(u, v)`` with neighbouring slots
``spacing`` apart; the pattern is centred on its mean, rotated by ``yaw_deg`` and
placed in the horizontal plane (``u, v`` → ``x, y``) or a vertical one
(``u, v`` → horizontal, ``z``).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, TypeAdapter, model_validator
from scipy.spatial import cKDTree

from ldectl.specs.base import FieldError, Vec3, VersionedSpec

_ROW_STEP = math.sqrt(3.0) / 2.0  # rows of a triangular lattice sit this far apart per unit spacing


class _FormationBase(VersionedSpec):
    name: str | None = Field(default=None, description="Display name (files shipped with ldectl set it).")
    description: str | None = Field(default=None, description="Free text shown by `formations show`.")
    spacing: float = Field(
        default=4.0,
        gt=0.0,
        description="Distance between neighbouring slots in metres (ours: 4 m, above d_safe = 2 m).",
    )
    yaw_deg: float = Field(default=0.0, description="Rotation of the shape about the vertical axis, degrees.")
    plane: Literal["horizontal", "vertical"] = Field(
        default="horizontal", description="Plane the shape lies in: horizontal (x-y) or vertical (along yaw, z)."
    )

    def pattern(self) -> np.ndarray:
        """The 2-D layout ``(N, 2)`` in metres before centring and rotation."""
        raise NotImplementedError  # every concrete kind overrides this

    @property
    def n_slots(self) -> int:
        """Number of slots N."""
        return int(self.pattern().shape[0])

    def slot_offsets(self) -> np.ndarray:
        """Slot offsets ``(N, 3)`` in metres, centred on the formation centre."""
        with np.errstate(over="ignore", invalid="ignore"):  # absurd sizes give inf/nan, rejected by _slots_apart
            return self._place(self.pattern().astype(np.float64))

    def _place(self, uv: np.ndarray) -> np.ndarray:
        """Centre the pattern ``(N, 2)`` (or explicit points ``(N, 3)``), lay it in its plane, yaw it."""
        if uv.shape[1] == 3:  # explicit 3-D points are used as given (after centring)
            xyz = uv - uv.mean(axis=0)
        else:
            uv = uv - uv.mean(axis=0)
            zeros = np.zeros(len(uv))
            if self.plane == "horizontal":
                xyz = np.stack([uv[:, 0], uv[:, 1], zeros], axis=1)
            else:
                xyz = np.stack([uv[:, 0], zeros, uv[:, 1]], axis=1)
        yaw = math.radians(self.yaw_deg)
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        out = xyz @ rot.T
        out[np.abs(out) < 1e-12] = 0.0
        return out

    def min_slot_distance(self) -> float:
        """Smallest distance between two slots (inf for a single slot)."""
        offsets = self.slot_offsets()
        if len(offsets) < 2:
            return math.inf
        # nearest-neighbour query: the pairwise matrix of a 64 x 64 grid would take 400 MB
        dist, _ = cKDTree(offsets).query(offsets, k=2)
        return float(dist[:, 1].min())

    @model_validator(mode="after")
    def _slots_apart(self) -> _FormationBase:
        # A formation alone is checked against the default drone collision distance;
        # a scenario with another distance re-checks the pair (see specs.checks).
        from ldectl.specs.scenario import DroneSpec

        limit = DroneSpec.model_fields["collision_distance"].default
        blamed = "points" if "points" in type(self).model_fields else "spacing"
        if not np.isfinite(self.slot_offsets()).all():
            raise FieldError(blamed, "slot offsets overflow (not finite numbers); the formation is far too large: lower its size")
        closest = self.min_slot_distance()
        if closest < limit:
            raise FieldError(
                blamed,
                f"slots {closest:.3g} m apart overlap: two drones closer than the "
                f"collision distance {limit} m collide; spread the slots or raise spacing",
            )
        return self


class TriangleFormation(_FormationBase):
    """Rows of 1, 2, …, ``rows`` slots (10 slots for 4 rows, the paper's triangle)."""

    kind: Literal["triangle"]
    rows: int = Field(default=4, ge=1, le=64, description="Number of rows; row r holds r slots.")

    def pattern(self) -> np.ndarray:
        pts = [((c - r / 2.0) * self.spacing, -r * _ROW_STEP * self.spacing) for r in range(self.rows) for c in range(r + 1)]
        return np.array(pts)


class SquareFormation(_FormationBase):
    """A ``side`` × ``side`` grid; hollow (its perimeter, 12 for side 4) or filled."""

    kind: Literal["square"]
    side: int = Field(default=4, ge=1, le=64, description="Slots along one side.")
    filled: bool = Field(default=False, description="Fill the interior (side² slots) instead of the perimeter only.")

    def pattern(self) -> np.ndarray:
        n = self.side
        pts = [
            (i * self.spacing, j * self.spacing)
            for j in range(n)
            for i in range(n)
            if self.filled or i in (0, n - 1) or j in (0, n - 1)
        ]
        return np.array(pts)


class CrossFormation(_FormationBase):
    """A centre slot and four arms (9 slots for arms of 2, the paper's cross)."""

    kind: Literal["cross"]
    arm: int = Field(default=2, ge=0, le=16, description="Slots on each of the four arms.")

    def pattern(self) -> np.ndarray:
        pts = [(0.0, 0.0)]
        for k in range(1, self.arm + 1):
            d = k * self.spacing
            pts += [(d, 0.0), (-d, 0.0), (0.0, d), (0.0, -d)]
        return np.array(pts)


class DiamondFormation(_FormationBase):
    """Rows of 1, 2, …, ``width``, …, 2, 1 slots on a triangular lattice (9 for width 3)."""

    kind: Literal["diamond"]
    width: int = Field(default=3, ge=1, le=32, description="Slots in the widest (middle) row.")

    def pattern(self) -> np.ndarray:
        sizes = list(range(1, self.width + 1)) + list(range(self.width - 1, 0, -1))
        pts = [
            ((c - (n - 1) / 2.0) * self.spacing, -r * _ROW_STEP * self.spacing)
            for r, n in enumerate(sizes)
            for c in range(n)
        ]
        return np.array(pts)


class RectangleFormation(_FormationBase):
    """A filled ``rows`` × ``cols`` grid (the paper's 2×4 and 3×4 rectangles)."""

    kind: Literal["rectangle"]
    rows: int = Field(default=2, ge=1, le=64, description="Rows (across the direction of yaw).")
    cols: int = Field(default=4, ge=1, le=64, description="Columns.")

    def pattern(self) -> np.ndarray:
        return np.array([(c * self.spacing, -r * self.spacing) for r in range(self.rows) for c in range(self.cols)])


class GridFormation(_FormationBase):
    """``count`` slots filling rows of ⌈√count⌉ columns, for any N."""

    kind: Literal["grid"]
    count: int = Field(ge=1, le=1024, description="Number of slots.")

    def pattern(self) -> np.ndarray:
        cols = math.ceil(math.sqrt(self.count))
        return np.array([((k % cols) * self.spacing, -(k // cols) * self.spacing) for k in range(self.count)])


class LineFormation(_FormationBase):
    """``count`` slots in a row across the direction of flight."""

    kind: Literal["line"]
    count: int = Field(ge=1, le=1024, description="Number of slots.")

    def pattern(self) -> np.ndarray:
        return np.array([(k * self.spacing, 0.0) for k in range(self.count)])


class WedgeFormation(_FormationBase):
    """A V: a leading slot and two trailing arms at ``half_angle_deg`` from the axis."""

    kind: Literal["wedge"]
    count: int = Field(ge=1, le=1024, description="Number of slots.")
    half_angle_deg: float = Field(default=45.0, gt=0.0, le=90.0, description="Angle between each arm and the axis.")

    def pattern(self) -> np.ndarray:
        a = math.radians(self.half_angle_deg)
        pts = [(0.0, 0.0)]
        for k in range(1, self.count):
            step = (k + 1) // 2
            side = 1.0 if k % 2 else -1.0
            pts.append((side * step * self.spacing * math.sin(a), -step * self.spacing * math.cos(a)))
        return np.array(pts)


class CircleFormation(_FormationBase):
    """``count`` slots evenly on a circle; neighbours ``spacing`` apart unless ``radius`` is set."""

    kind: Literal["circle"]
    count: int = Field(ge=1, le=1024, description="Number of slots.")
    radius: float | None = Field(default=None, gt=0.0, description="Circle radius in metres; default from spacing.")

    def pattern(self) -> np.ndarray:
        if self.count == 1:
            return np.zeros((1, 2))
        r = self.radius if self.radius is not None else self.spacing / (2.0 * math.sin(math.pi / self.count))
        ang = 2.0 * math.pi * np.arange(self.count) / self.count
        return np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)


class ShellFormation(_FormationBase):
    """``count`` slots spread evenly over a sphere (a Fibonacci lattice): a 3-D swarm for any N.

    Neighbouring slots lie about ``spacing`` apart unless ``radius`` is set (ours: R = spacing·√N / 3.6,
    which puts the closest pair of a 64-slot shell about 3.4 m apart at the default 4 m spacing).
    """

    kind: Literal["shell"]
    count: int = Field(ge=1, le=1024, description="Number of slots.")
    radius: float | None = Field(default=None, gt=0.0, description="Sphere radius in metres; default from spacing.")

    def pattern(self) -> np.ndarray:
        n = self.count
        if n == 1:
            return np.zeros((1, 3))
        r = self.radius if self.radius is not None else self.spacing * math.sqrt(n) / 3.6
        k = np.arange(n) + 0.5
        z = 1.0 - 2.0 * k / n
        ring = np.sqrt(1.0 - z * z)
        angle = math.pi * (3.0 - math.sqrt(5.0)) * k
        return r * np.stack([ring * np.cos(angle), ring * np.sin(angle), z], axis=1)


class PointsFormation(_FormationBase):
    """Explicit slot offsets in metres (3-D; centred on their mean, then yawed)."""

    kind: Literal["points"]
    points: list[Vec3] = Field(min_length=1, max_length=1024, description="Slot offsets [x, y, z] in metres.")

    def pattern(self) -> np.ndarray:
        return np.array(self.points, dtype=np.float64)


FormationSpec = Annotated[
    TriangleFormation
    | SquareFormation
    | CrossFormation
    | DiamondFormation
    | RectangleFormation
    | GridFormation
    | LineFormation
    | WedgeFormation
    | CircleFormation
    | ShellFormation
    | PointsFormation,
    Field(discriminator="kind"),
]
FORMATION_KINDS = (
    "triangle", "square", "cross", "diamond", "rectangle", "grid", "line", "wedge", "circle", "shell", "points",
)
formation_adapter: TypeAdapter[FormationSpec] = TypeAdapter(FormationSpec)
