"""The one obstacle model: circles (radii grown by the body once) and walls, fed by layers.

Planner, collision monitor, sim and Rerun bridge all measure clearances to an
:class:`Obstacles` ((G1), (G2) of :mod:`apfnav.common.geometry`), so none of them
keeps arrays of its own. Where a core's obstacles come from is chosen once, at
wiring, as an :class:`ObstacleFeed`:

- ``map``: the static layer alone (``<ns>/obstacles``: the circles and walls the map lists);
- ``scan``: the obstacle layer alone (``<ns>/scan``: every return, movers too, nothing else);
- ``layered``: both, as Nav2's costmap layers its static map and its sensors:

(O1) the obstacle layer of a layered feed keeps only the returns the map does not explain: a return
     q is the map's when its distance to a mapped surface, min(|‖q − c_i‖ − r_i|, dist(q, wall_j)),
     is below ε (5 σ of the LDS-01's range noise), so a mapped obstacle repels once, not twice;
(O2) the obstacles a core sees are the static layer's circles and walls plus the obstacle layer's
     circles, each grown by the body radius r_b once, when the layer is set. A layer's circle may be
     marked moving (the route's grid has not seen it stand still): the route knows nothing of it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal, NamedTuple

import numpy as np

from .geometry import circle_clearances, segment_clearances
from .messages import LaserScan, ObstacleMap, Odometry, Workspace
from .scan import PlacedScan, ScanPlacer

#: Where a core takes its obstacles from (see the module docstring).
ObstacleSource = Literal["map", "scan", "layered"]
OBSTACLE_SOURCES: tuple[ObstacleSource, ...] = ("map", "scan", "layered")

#: (O1)'s ε: a return this close to a mapped surface is that surface (LDS-01: σ = 0.01 m).
EXPLAINED_BY_MAP_M = 0.05

_EMPTY = np.empty(0)
_NO_INDICES = np.empty(0, dtype=np.intp)

#: Obstacle sets with more circles and walls than this are bucketed (:class:`NearIndex`); below it one numpy
#: pass over them all costs less than the lookup.
INDEX_FROM = 64
#: The buckets' side, m: a few cells per circle at the field's reach.
BUCKET_M = 1.0
#: The exact nearest clearance is looked for this near first, then this far (:meth:`Obstacles.circle_clearance`).
NEAREST_REACHES_M = (1.0, 5.0)


Walls = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class NearIndex:
    """Grid buckets over circles and walls: for a point, the few whose clearance may be below ``reach_m``.

    Each circle is listed in every bucket that the box of its disc grown by ``reach_m`` touches, each wall in
    every bucket that its segment's box grown by the body radius and ``reach_m`` touches. A point's
    candidates are its bucket's lists, in ascending index order: every circle with (G1) clearance below
    ``reach_m`` and every wall with (G2) clearance below it is among them. The candidates are a superset, so
    a core that evaluates them as it would evaluate all, and keeps the same terms, gets the same bits; its
    cost follows what is near, not how much there is.
    """

    def __init__(self, obstacles: Obstacles, reach_m: float, bucket_m: float = BUCKET_M) -> None:
        o, margin = obstacles, 1e-6  # the boxes' rounding: never a bucket short
        grow_c = o.grown + reach_m + margin
        grow_w = o.body_radius_m + reach_m + margin
        boxes_c = (o.cx - grow_c, o.cy - grow_c, o.cx + grow_c, o.cy + grow_c)
        boxes_w = (
            np.minimum(o.x1, o.x2) - grow_w,
            np.minimum(o.y1, o.y2) - grow_w,
            np.maximum(o.x1, o.x2) + grow_w,
            np.maximum(o.y1, o.y2) + grow_w,
        )
        lo_x, lo_y, hi_x, hi_y = (np.concatenate([c, w]) for c, w in zip(boxes_c, boxes_w, strict=True))
        self.bucket_m = bucket_m
        self.x0 = float(lo_x.min()) if lo_x.size else 0.0
        self.y0 = float(lo_y.min()) if lo_y.size else 0.0
        self.cols = int((float(hi_x.max()) - self.x0) // bucket_m) + 1 if lo_x.size else 1
        self.rows = int((float(hi_y.max()) - self.y0) // bucket_m) + 1 if lo_y.size else 1
        self._circles = self._buckets(*boxes_c)
        self._walls = self._buckets(*boxes_w)

    def _buckets(self, lo_x: np.ndarray, lo_y: np.ndarray, hi_x: np.ndarray, hi_y: np.ndarray) -> tuple:
        """(offsets, items): bucket k lists items[offsets[k]:offsets[k + 1]], ascending."""
        n_buckets = self.rows * self.cols
        if not lo_x.size:
            return np.zeros(n_buckets + 1, dtype=np.intp), _NO_INDICES
        j0, j1 = ((v - self.x0) // self.bucket_m for v in (lo_x, hi_x))
        i0, i1 = ((v - self.y0) // self.bucket_m for v in (lo_y, hi_y))
        j0, j1 = np.clip(j0, 0, self.cols - 1).astype(np.intp), np.clip(j1, 0, self.cols - 1).astype(np.intp)
        i0, i1 = np.clip(i0, 0, self.rows - 1).astype(np.intp), np.clip(i1, 0, self.rows - 1).astype(np.intp)
        width = j1 - j0 + 1
        counts = width * (i1 - i0 + 1)
        item = np.repeat(np.arange(lo_x.size, dtype=np.intp), counts)
        local = np.arange(item.size) - np.repeat(np.cumsum(counts) - counts, counts)
        bucket = (i0[item] + local // width[item]) * self.cols + j0[item] + local % width[item]
        order = np.lexsort((item, bucket))
        offsets = np.zeros(n_buckets + 1, dtype=np.intp)
        np.cumsum(np.bincount(bucket, minlength=n_buckets), out=offsets[1:])
        return offsets, item[order]

    def near(self, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
        """(circles, walls): the indices, ascending, of those whose clearance at (x, y) may be below the reach."""
        j = math.floor((x - self.x0) / self.bucket_m)
        i = math.floor((y - self.y0) / self.bucket_m)
        if not (0 <= i < self.rows and 0 <= j < self.cols):  # beyond every box: nothing is that near
            return _NO_INDICES, _NO_INDICES
        k = i * self.cols + j
        (c_off, c_items), (w_off, w_items) = self._circles, self._walls
        return c_items[c_off[k] : c_off[k + 1]], w_items[w_off[k] : w_off[k + 1]]


def workspace_walls(workspace: Workspace | None) -> Walls | None:
    """The workspace's four edges as wall segments (x1, y1, x2, y2), counter-clockwise; None without one."""
    if workspace is None:
        return None
    w = workspace
    xs, ys = np.array([w.x_min, w.x_max, w.x_max, w.x_min]), np.array([w.y_min, w.y_min, w.y_max, w.y_max])
    return xs, ys, np.roll(xs, -1), np.roll(ys, -1)


def map_segments(obstacle_map: ObstacleMap) -> np.ndarray:
    """The workspace's four edges and the map's walls as (x1, y1, x2, y2) rows: every surface that is a
    segment (what a pedestrian keeps off, what a scan is matched to)."""
    edges = np.column_stack(workspace_walls(obstacle_map.workspace))  # type: ignore[arg-type]
    walls = np.column_stack(
        [obstacle_map.wall_x1, obstacle_map.wall_y1, obstacle_map.wall_x2, obstacle_map.wall_y2]
    ).reshape(-1, 4)
    return np.vstack([edges, walls])


class LayeredIndex:
    """A static set's :class:`NearIndex` serving that set with a layer's circles and walls after its own
    (:meth:`Obstacles.with_layer`): the layer's are candidates everywhere. A layer lives one scan, too short
    for buckets of its own to pay; the static set's are made once."""

    def __init__(self, static_index: NearIndex, static: Obstacles, merged: Obstacles) -> None:
        self._static_index = static_index
        self._more_circles = np.arange(len(static.cx), len(merged.cx), dtype=np.intp)
        self._more_walls = np.arange(len(static.x1), len(merged.x1), dtype=np.intp)

    def near(self, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`NearIndex.near`: the static set's near ones, then the layer's, ascending."""
        circles, walls = self._static_index.near(x, y)
        if self._more_circles.size:
            circles = np.concatenate([circles, self._more_circles])
        if self._more_walls.size:
            walls = np.concatenate([walls, self._more_walls])
        return circles, walls


class Layer(NamedTuple):
    """An obstacle layer: circles (centres, radii not grown, which of them move; None: none), and (S4p)
    polylines as wall segments with a group per segment (one term per group: its nearest point)."""

    xs: np.ndarray
    ys: np.ndarray
    radii: np.ndarray
    moving: np.ndarray | None = None
    segments: Walls | None = None
    groups: np.ndarray | None = None

    def unexplained(self, static: Obstacles, within_m: float) -> Layer:
        """(O1): the layer without what ``static`` explains (a segment goes when both its ends are explained)."""
        keep = ~explained(static, self.xs, self.ys, within_m)
        moving = None if self.moving is None else self.moving[keep]
        segments, groups = self.segments, self.groups
        if segments is not None and len(segments[0]):
            x1, y1, x2, y2 = segments
            stay = ~(explained(static, x1, y1, within_m) & explained(static, x2, y2, within_m))
            segments = (x1[stay], y1[stay], x2[stay], y2[stay])
            groups = None if groups is None else groups[stay]
        return Layer(self.xs[keep], self.ys[keep], self.radii[keep], moving, segments, groups)


@dataclass(frozen=True)
class Obstacles:
    """Circles (centres, radii grown by the body) and wall segments, as arrays (G1, G2)."""

    cx: np.ndarray
    cy: np.ndarray
    grown: np.ndarray
    x1: np.ndarray
    y1: np.ndarray
    x2: np.ndarray
    y2: np.ndarray
    body_radius_m: float
    #: The map's workspace, when the obstacles come from one.
    workspace: Workspace | None = None
    #: Per circle, does it move (a layer's, :class:`Layer`); None: nothing moves.
    moving: np.ndarray | None = None
    #: Per wall, its group: walls of one group are one term, at the nearest of them (S4p); None: each its own.
    wall_group: np.ndarray | None = None
    #: :meth:`_index_for`'s, by reach (made when first asked for; a changed copy starts without).
    _indices: dict[float, NearIndex | LayeredIndex | None] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )
    #: Set by :meth:`with_layer`: the obstacles whose circles and walls come first here (their buckets serve).
    _static: Obstacles | None = field(default=None, init=False, repr=False, compare=False)

    @classmethod
    def none(cls, body_radius_m: float) -> Obstacles:
        return cls(_EMPTY, _EMPTY, _EMPTY, _EMPTY, _EMPTY, _EMPTY, _EMPTY, body_radius_m)

    @classmethod
    def of_map(cls, obstacle_map: ObstacleMap, body_radius_m: float) -> Obstacles:
        m = obstacle_map
        return cls(
            cx=np.asarray(m.xs, dtype=float),
            cy=np.asarray(m.ys, dtype=float),
            grown=np.asarray(m.radii, dtype=float) + body_radius_m,
            x1=np.asarray(m.wall_x1, dtype=float),
            y1=np.asarray(m.wall_y1, dtype=float),
            x2=np.asarray(m.wall_x2, dtype=float),
            y2=np.asarray(m.wall_y2, dtype=float),
            body_radius_m=body_radius_m,
            workspace=m.workspace,
        )

    @classmethod
    def of_circles(cls, xs: np.ndarray, ys: np.ndarray, radii: np.ndarray, body_radius_m: float) -> Obstacles:
        none = cls.none(body_radius_m)
        return none.with_layer(Layer(xs, ys, radii))

    def with_layer(self, layer: Layer) -> Obstacles:
        """(O2): these obstacles plus a layer's circles (``moving`` marking those that move) and grouped segments."""
        xs, ys, radii, moving = layer.xs, layer.ys, layer.radii, layer.moving
        grown = np.asarray(radii, dtype=float) + self.body_radius_m
        if not self.cx.size:  # the common case (scan alone): no copy of the map's circles to make
            cx, cy = np.ascontiguousarray(xs, dtype=float), np.ascontiguousarray(ys, dtype=float)
        else:
            cx, cy = np.concatenate([self.cx, xs]), np.concatenate([self.cy, ys])
            grown = np.concatenate([self.grown, grown])
        if moving is not None or self.moving is not None:
            mine = np.zeros(len(self.cx), dtype=bool) if self.moving is None else self.moving
            more = np.zeros(len(xs), dtype=bool) if moving is None else np.asarray(moving, dtype=bool)
            moving = np.concatenate([mine, more])
        walls, group = self.walls, self.wall_group
        if layer.segments is not None and len(layer.segments[0]):
            n = len(self.x1)
            mine = np.arange(n) if group is None else group
            first = int(mine.max()) + 1 if n else 0
            more = np.arange(len(layer.segments[0])) if layer.groups is None else layer.groups
            walls = tuple(np.concatenate([a, b]) for a, b in zip(walls, layer.segments, strict=True))  # type: ignore[assignment]
            group = np.concatenate([mine, first + more])
        merged = Obstacles(cx, cy, grown, *walls, self.body_radius_m, self.workspace, moving, group)
        object.__setattr__(merged, "_static", self)
        return merged

    @property
    def count(self) -> int:
        """Circles plus walls: the repulsive terms a field over them may have."""
        return len(self.cx) + len(self.x1)

    @property
    def walls(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.x1, self.y1, self.x2, self.y2

    def _index_for(self, reach_m: float) -> NearIndex | LayeredIndex | None:
        """The buckets for ``reach_m``, or None where they would not pay: a set of more than
        :data:`INDEX_FROM` gets a :class:`NearIndex`, one layered onto such a set (a scan's layer on a big map)
        that set's (:class:`LayeredIndex`), so a new scan builds nothing; a layer onto a few gets none."""
        if reach_m in self._indices:  # None too: asked every step
            return self._indices[reach_m]
        static = self._static
        index: NearIndex | LayeredIndex | None = None
        if static is None:
            if self.count > INDEX_FROM:
                index = NearIndex(self, reach_m)
        else:
            static_index = static._index_for(reach_m)
            if static_index is not None:
                index = LayeredIndex(static_index, static, self)  # type: ignore[arg-type]
        self._indices[reach_m] = index
        return index

    def near(self, x: float, y: float, reach_m: float) -> tuple[np.ndarray | slice, np.ndarray | slice]:
        """(circles, walls) that may be within ``reach_m`` of the body at (x, y): indices from the buckets,
        or every one (a slice) when there are too few for them."""
        index = self._index_for(reach_m)
        return (slice(None), slice(None)) if index is None else index.near(x, y)

    def circle_clearances(
        self, x: float, y: float, which: np.ndarray | slice = slice(None)
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(G1) to every circle (or those ``which`` picks): (clearance, n_x, n_y)."""
        return circle_clearances(x - self.cx[which], y - self.cy[which], self.grown[which])

    def wall_clearances(
        self, x: float, y: float, which: np.ndarray | slice = slice(None)
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(G2) to every wall (or those ``which`` picks): (clearance, n_x, n_y)."""
        x1, y1, x2, y2 = (v[which] for v in self.walls)
        return segment_clearances(x, y, x1, y1, x2, y2, self.body_radius_m)

    def circle_clearance(self, x: float, y: float) -> float:
        """Smallest (G1) clearance to a circle (inf: none)."""
        return self._smallest(x, y, 0, self.circle_clearances)

    def wall_clearance(self, x: float, y: float) -> float:
        """Smallest (G2) clearance to a wall (inf: none)."""
        return self._smallest(x, y, 1, self.wall_clearances)

    def _smallest(self, x: float, y: float, kind: int, clearances: Callable[..., tuple]) -> float:
        """The smallest of ``clearances`` (circles: ``kind`` 0, walls: 1): of the near ones within the first of
        :data:`NEAREST_REACHES_M` that holds one nearer than it (any nearer would be among them), else of all."""
        if not (self.cx, self.x1)[kind].size:
            return float("inf")
        for reach in NEAREST_REACHES_M:
            which = self.near(x, y, reach)[kind]
            if isinstance(which, slice):
                break
            if which.size:
                nearest = float(np.min(clearances(x, y, which)[0]))
                if nearest < reach:
                    return nearest
        return float(np.min(clearances(x, y)[0]))

    def overlap_at(self, x: float, y: float) -> float:
        """How far the body at (x, y) would overlap the nearest circle or wall (0: it fits)."""
        return max(0.0, -min(self.circle_clearance(x, y), self.wall_clearance(x, y)))


def explained(obstacles: Obstacles, xs: np.ndarray, ys: np.ndarray, within_m: float = EXPLAINED_BY_MAP_M) -> np.ndarray:
    """(O1): per point, does it lie within ``within_m`` of a surface of ``obstacles``?"""
    xs, ys = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)
    near = np.zeros(xs.shape, dtype=bool)
    if not xs.size:
        return near
    # Only what reaches into the points' box can explain one of them (a scan's, on a big map: a few).
    grow = within_m + 1e-9  # the box's rounding: never one short
    lo_x, hi_x, lo_y, hi_y = xs.min() - grow, xs.max() + grow, ys.min() - grow, ys.max() + grow
    radii = obstacles.grown - obstacles.body_radius_m
    cx, cy = obstacles.cx, obstacles.cy
    c = np.flatnonzero((cx + radii >= lo_x) & (cx - radii <= hi_x) & (cy + radii >= lo_y) & (cy - radii <= hi_y))
    if c.size:
        dist = np.hypot(xs[:, None] - cx[None, c], ys[:, None] - cy[None, c])
        near |= np.any(np.abs(dist - radii[None, c]) < within_m, axis=1)
    x1, y1, x2, y2 = obstacles.walls
    walls = np.flatnonzero(
        (np.maximum(x1, x2) >= lo_x)
        & (np.minimum(x1, x2) <= hi_x)
        & (np.maximum(y1, y2) >= lo_y)
        & (np.minimum(y1, y2) <= hi_y)
    )
    for j in walls:  # walls are few; each is one vectorised pass over the points
        d, _, _ = segment_clearances(xs, ys, x1[j], y1[j], x2[j], y2[j], 0.0)  # type: ignore[arg-type]
        near |= d < within_m
    return near


#: What a core makes of a placed scan: the obstacle layer's circles.
ScanCircles = Callable[[PlacedScan], Layer]


class ObstacleFeed:
    """One core's obstacles from its source: the only place map, scan and layered are told apart.

    A shell (or the in-process loop) hands it every obstacle map, scan and odometry it has; the feed
    says which of them it wants (:attr:`wants_map`, :attr:`wants_scan`), keeps the layers, and gives
    the core the merged :class:`Obstacles` (O2) through ``apply`` whenever a layer changes.
    ``on_map`` also sees each new map, and whether scans join it (the planner's routes grid it);
    ``scan_circles`` turns a placed scan into the obstacle layer's circles (the planner's
    representatives, the monitor's points).
    ``safety`` (the collision monitor): the scan is watched whatever the source, since a map can be wrong;
    ``explained_by_map_m`` None: no return is dropped as the map's (O1), a stop zone may double up.
    """

    def __init__(
        self,
        source: ObstacleSource,
        body_radius_m: float,
        apply: Callable[[Obstacles], None],
        *,
        scan_reach_m: float = 0.0,
        scan_circles: ScanCircles | None = None,
        on_map: Callable[[ObstacleMap, bool], None] | None = None,
        explained_by_map_m: float | None = EXPLAINED_BY_MAP_M,
        safety: bool = False,
        keepout_walls: Walls | None = None,
        bounds_are_walls: bool = False,
    ) -> None:
        if source not in OBSTACLE_SOURCES:
            raise ValueError(f"obstacle source {source!r} is not one of {', '.join(OBSTACLE_SOURCES)}")
        self.source = source
        self.wants_map = source != "scan"
        self.wants_scan = (source != "map" or safety) and scan_circles is not None
        self.body_radius_m = body_radius_m
        #: Keep-out zones' edges (:mod:`apfnav.common.zones`): walls of every source, the scan's too.
        self._keepout = keepout_walls
        self._bounds_are_walls = bounds_are_walls
        self.static = self._with_keepout(Obstacles.none(body_radius_m))
        self.obstacles = self.static
        #: Until the map has come, a feed that wants one has no world to plan in.
        self.ready = not self.wants_map
        self.map: ObstacleMap | None = None
        self._apply = apply
        self._on_map = on_map
        self._scan_circles = scan_circles
        self._explained_m = explained_by_map_m if source == "layered" else None
        self._placer = ScanPlacer(scan_reach_m) if self.wants_scan else None
        self._layer = Layer(_EMPTY, _EMPTY, _EMPTY)

    def on_map(self, obstacle_map: ObstacleMap) -> None:
        if not self.wants_map:
            return
        if obstacle_map == self.map:  # the same map again changes nothing (not even a blend between scans)
            return
        self.map = obstacle_map
        self.static = self._with_keepout(Obstacles.of_map(obstacle_map, self.body_radius_m))
        if self._on_map is not None:
            self._on_map(obstacle_map, self.wants_scan)
        self.ready = True
        self._merge()

    def on_scan(self, scan: LaserScan) -> None:
        if self._placer is not None:
            self._placer.on_scan(scan)

    def on_odom(self, odom: Odometry) -> PlacedScan | None:
        """Remember the pose; with a scan newly placed by it, the obstacle layer is that scan's."""
        if self._placer is None:
            return None
        placed = self._placer.on_odom(odom)
        if placed is not None:
            layer = self._scan_circles(placed)  # type: ignore[misc]
            if self._explained_m is not None and self.static.count:
                layer = layer.unexplained(self.static, self._explained_m)
            self._layer = layer
            self._merge()
        return placed

    def _with_keepout(self, obstacles: Obstacles) -> Obstacles:
        """The static layer with the keep-out edges, and (``bounds_are_walls``) the map's workspace edges, as walls."""
        bounds = workspace_walls(obstacles.workspace) if self._bounds_are_walls else None
        more = [w for w in (self._keepout, bounds) if w is not None]
        if not more:
            return obstacles
        x1, y1, x2, y2 = (np.concatenate(parts) for parts in zip(obstacles.walls, *more, strict=True))
        return replace(obstacles, x1=x1, y1=y1, x2=x2, y2=y2)

    def _merge(self) -> None:
        self.obstacles = self.static.with_layer(self._layer)
        self._apply(self.obstacles)
