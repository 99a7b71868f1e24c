"""Keep-out and speed zones (docs/contract/scenarios.md, "Zones"; Nav2's keepout and speed filters).

A zone is a polygon of the scenario. Keep-out zones are not obstacles for the sim (nothing stops the
body there): the planner treats their edges as walls (the field repels from them, routes never cross
them), the navigator rejects a goal inside one, and the sim counts each entry of the body into one
(:class:`ZoneWatch`). A speed zone caps the controller's v while the body centre is inside it
(:meth:`Zones.speed_cap`), and the sim records the highest speed there. Distances are (G5) of
:mod:`apfnav.common.geometry`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import polygon_clearance
from .scenario import World

#: A speed zone's cap holds this far outside it too: the half second a Waffle Pi at full speed takes to
#: get there, so it is slow on entering, not just after.
SPEED_ZONE_REACH_M = 0.15


@dataclass(frozen=True)
class Zones:
    """The scenario's zones as arrays: each keep-out and speed zone's vertices, and the speed caps."""

    keepout: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
    speed: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
    caps_mps: tuple[float, ...] = ()

    @classmethod
    def of(cls, world: World) -> Zones:
        def arrays(points: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
            xy = np.asarray(points, dtype=float)
            return xy[:, 0].copy(), xy[:, 1].copy()

        return cls(
            keepout=tuple(arrays(z.points) for z in world.keepout),
            speed=tuple(arrays(z.points) for z in world.speed_zones),
            caps_mps=tuple(z.max_speed_mps for z in world.speed_zones),
        )

    def __bool__(self) -> bool:
        return bool(self.keepout or self.speed)

    def keepout_walls(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every keep-out edge as a segment (x1, y1, x2, y2): what the planner repels from and routes round."""
        if not self.keepout:
            empty = np.empty(0)
            return empty, empty, empty, empty
        x1 = np.concatenate([xs for xs, _ in self.keepout])
        y1 = np.concatenate([ys for _, ys in self.keepout])
        x2 = np.concatenate([np.roll(xs, -1) for xs, _ in self.keepout])
        y2 = np.concatenate([np.roll(ys, -1) for _, ys in self.keepout])
        return x1, y1, x2, y2

    def keepout_overlap(self, x: float, y: float, body_radius_m: float) -> int | None:
        """The index of a keep-out zone the body at (x, y) overlaps, or None."""
        for i, (xs, ys) in enumerate(self.keepout):
            if polygon_clearance(x, y, xs, ys, body_radius_m) < 0.0:
                return i
        return None

    def speed_cap(self, x: float, y: float, reach_m: float = 0.0) -> float | None:
        """The lowest cap of the speed zones within ``reach_m`` of (x, y) (inside: 0), m/s (None: no zone)."""
        caps = [
            cap
            for (xs, ys), cap in zip(self.speed, self.caps_mps, strict=True)
            if polygon_clearance(x, y, xs, ys, 0.0) < reach_m
        ]
        return min(caps) if caps else None

    def speeds_inside(self, x: float, y: float) -> list[bool]:
        return [self.contains(xs, ys, x, y) for xs, ys in self.speed]

    @staticmethod
    def contains(xs: np.ndarray, ys: np.ndarray, x: float, y: float) -> bool:
        return polygon_clearance(x, y, xs, ys, 0.0) < 0.0


@dataclass
class ZoneWatch:
    """The sim's ground truth about zones: entries of the body into keep-out zones (each counts once),
    and the highest |v| with the body centre inside each speed zone."""

    zones: Zones
    body_radius_m: float
    keepout_violations: int = 0
    max_speed_mps: list[float] = field(default_factory=list)
    _inside: bool = False

    @classmethod
    def of(cls, world: World) -> ZoneWatch:
        zones = Zones.of(world)
        return cls(zones, world.robot_radius, max_speed_mps=[0.0] * len(zones.speed))

    def step(self, x: float, y: float, v: float) -> None:
        if not self.zones:
            return
        inside = self.zones.keepout_overlap(x, y, self.body_radius_m) is not None
        self.keepout_violations += inside and not self._inside
        self._inside = inside
        for i, within in enumerate(self.zones.speeds_inside(x, y)):
            if within:
                self.max_speed_mps[i] = max(self.max_speed_mps[i], abs(v))

    def max_speeds(self) -> list[float] | None:
        return [round(s, 6) for s in self.max_speed_mps] if self.max_speed_mps else None


__all__ = ["ZoneWatch", "Zones"]
