"""What the page draws that does not change during a flight: the area, the no-fly zones and the
swarms (names, colours, vehicle radii and names), in the mission frame (ENU metres)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

#: Swarm colours, in mission order (Okabe-Ito, told apart with the common colour blindnesses).
SWARM_COLOURS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442", "#000000")

Ring = tuple[tuple[float, float], ...]
"""A polygon's vertices `(k, 2)`, mission ENU metres (east, north)."""


@dataclass(frozen=True)
class SceneSwarm:
    """One swarm as the page draws it."""

    name: str
    colour: str
    """CSS colour of its vehicles and cells."""
    radius_m: float
    """Its vehicles' disc radius (drawn to scale), metres."""
    vehicles: tuple[str, ...]
    """Its vehicles' names (``S1-0``), in mission order."""


@dataclass(frozen=True)
class Scene:
    """The mission as the page draws it (JSON through `as_dict`)."""

    mission: str
    area_enu_m: Ring
    """The area's outer ring (with no-fly zones, the free space's outer ring)."""
    zones_enu_m: tuple[Ring, ...]
    """Each no-fly zone's ring."""
    swarms: tuple[SceneSwarm, ...]

    def as_dict(self) -> dict[str, Any]:
        """Plain types for JSON."""
        return asdict(self)

    def swarm(self, name: str) -> SceneSwarm | None:
        """The swarm called `name`, or None."""
        return next((s for s in self.swarms if s.name == name), None)


def ring(vertices_enu_m: ArrayLike) -> Ring:
    """Any `(k, 2)` array-like as a `Ring` of floats (to the centimetre)."""
    points = np.asarray(vertices_enu_m, dtype=float).reshape(-1, 2)
    return tuple((round(float(x), 2), round(float(y), 2)) for x, y in points)


def colour_of(index: int) -> str:
    """The colour of the `index`-th swarm (cycling past the palette)."""
    return SWARM_COLOURS[index % len(SWARM_COLOURS)]


def build_scene(
    mission: str,
    area_enu_m: ArrayLike,
    zones_enu_m: Sequence[ArrayLike],
    swarms: Sequence[tuple[str, float, Sequence[str]]],
) -> Scene:
    """A Scene from plain parts: `swarms` is ``(name, radius_m, vehicle names)`` in mission order."""
    return Scene(
        mission=mission,
        area_enu_m=ring(area_enu_m),
        zones_enu_m=tuple(ring(z) for z in zones_enu_m),
        swarms=tuple(
            SceneSwarm(name=name, colour=colour_of(k), radius_m=float(radius_m), vehicles=tuple(names))
            for k, (name, radius_m, names) in enumerate(swarms)
        ),
    )
