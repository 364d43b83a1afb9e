"""One planning query: the `Scenario` type, its limits and its error kind."""
from __future__ import annotations

import dataclasses

import numpy as np

from nhastar_jax import schema
from nhastar_jax.motion import Vehicle

#: Largest map grid accepted (pixels): 16 M is 400 m x 400 m at 0.1 m. Every derived grid
#: (distance field, collision grid, condition image) has this size, so a finer or larger map
#: is refused up front instead of running out of memory.
MAX_CELLS = 16_000_000
#: Most obstacle vertices, segment ends and points one scenario may hold in all: map building
#: and the exact footprint test grow with them, and a fused sensor map of a parking lot holds
#: ~25,000 (5,000 segments and 20,000 points).
MAX_VERTICES = 50_000
#: Coarsest pixel accepted: the collision model keeps res/sqrt(2) of clearance per pixel.
MAX_RESOLUTION_M = 0.5


class ScenarioError(schema.ConfigError):
    """A scenario file or scenario object is malformed or infeasible."""


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """One planning query on a rectangular map.

    Attributes:
      width_m, height_m: map extent [m]; the map spans origin + [0, width] x [0, height].
      resolution_m: grid pixel size [m].
      obstacles: tuple of (V, 2) float64 polygons [m].
      start, goal: (3,) rear-axle poses x [m], y [m], heading [rad].
      vehicle: vehicle to plan for (None: the default `Vehicle()`).
      origin: (2,) lower-left corner [m].
      name: free-form label.
      polylines: open obstacle boundaries (fused sensor segments), each (V >= 2, 2) float64 [m];
        a sensed point is a polyline of two equal vertices.
    """
    width_m: float
    height_m: float
    obstacles: tuple
    start: np.ndarray
    goal: np.ndarray
    resolution_m: float = 0.1
    vehicle: Vehicle | None = None
    origin: tuple = (0.0, 0.0)
    name: str = ""
    polylines: tuple = ()

    @property
    def shape_hw(self) -> tuple[int, int]:
        return (int(round(self.height_m / self.resolution_m)),
                int(round(self.width_m / self.resolution_m)))

    @property
    def vehicle_or_default(self) -> Vehicle:
        return self.vehicle if self.vehicle is not None else Vehicle()


def with_vehicle(s: Scenario, vehicle: Vehicle) -> Scenario:
    return dataclasses.replace(s, vehicle=vehicle)
