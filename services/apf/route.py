"""Routes out of traps: an occupancy grid, its clearance, a global route and the sub-goals along it.

The pure core of the default profile's route (no I/O, no clock). Grid work is done by
maintained, C-backed libraries, chosen by measurement (``apfnav bench``'s route section):
``scipy.ndimage.distance_transform_edt`` for the clearance and ``pyastar2d`` (A* in C++) for the
search, about 3 × faster than scikit-image's ``MCP_Geometric`` (Dijkstra) on the same grids.

(P1) Grid: square cells of ``resolution_m`` over the planning window (the workspace, or a window
     round start and goal). A cell is occupied when an obstacle covers its centre: the map's
     circles rasterised, its walls sampled every half cell, the window's border (nothing beyond
     it is known). From the scan: log-odds per cell, +``HIT`` at each return, −``MISS`` at the
     cells a beam passed through; occupied once ``STATIC_LOG_ODDS`` is reached (seen standing
     still for four scans; a mover's trail clears again).
(P2) Clearance c = EDT(free) · resolution: the distance from a cell's centre to the nearest
     occupied cell's centre (within half a cell diagonal of the obstacle's surface).
(P3) Cost: ∞ where c < r_b (the body would overlap something); 1 + w ((r_b + m − c)/m)² where
     c < r_b + m; 1 beyond. The route keeps the margin m where the free space allows it and runs
     down the middle of a passage narrower than that.
(P4) Route: A* over the 8-connected grid from the robot's cell to the goal's (none: unreachable),
     its staircase smoothed by a moving average over ±``smoothing_m``.
(P5) Sub-goal: the point ``lookahead_m`` along the route beyond the robot's projection onto it,
     brought nearer (× 0.7 at a time) until the body reaches it in a straight line (every grid
     point on the chord has c ≥ r_b): the field's moving attractor.
(P6) Distance to go: the route's length beyond the robot's projection, plus the distance to it
     (what the stall detector measures progress by while a route is engaged: a route may lead
     away from the goal).
(P8) Bypass: when the field stalls on a route (it cannot pass where the route leads), the cells of the
     route's narrowest stretch ahead (within ``bypass_slack_m`` of its least clearance, the next
     look-ahead, widened by two cells, none within ``bypass_keep_m`` of the robot) are closed to it and the
     route is planned again from the robot: a wider way if there is one. At most ``max_bypasses``
     times per goal; with no other way the stall stands (and says so).
(P7) The straight line's check: a line to the goal measured c_line from (x₀, y₀) bounds the line
     from (x, y) by c_line − ‖(x, y) − (x₀, y₀)‖ (every point of one is that near the other), less
     two cells for sampling; while that bound clears the margin the line is not measured again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from types import ModuleType
from typing import Literal

import numpy as np

from apfnav.common.geometry import clip, inside_circles
from apfnav.common.messages import LaserScan, ObstacleMap, Odometry, Workspace
from apfnav.common.scan import sensor_at


def _libraries() -> tuple[ModuleType, ModuleType]:
    """(scipy.ndimage, pyastar2d), imported when a route is first needed: scipy alone takes 0.3 s to import, and
    only the planner of the default profile uses them (the sim, the controller and the tools never do)."""
    try:
        import pyastar2d
        from scipy import ndimage
    except ImportError as exc:  # core dependencies; a broken install gets one line, not a traceback
        raise ImportError(f"apfnav's routes need {exc.name}: pip install 'apfnav' (a core dependency)") from None
    return ndimage, pyastar2d


#: Scan log-odds: a return adds HIT to its cell, a beam passing through a cell subtracts MISS.
HIT = 0.9
MISS = 0.4
LOG_ODDS_LIMIT = 4.0
#: A cell is an obstacle for the route once this sure: four scans in a row (0.8 s at 5 Hz) saw it. A mover's
#: surface passes a cell in one or two scans, so the route is planned round what stands still and the field
#: (from each scan) and the collision monitor deal with what moves.
STATIC_LOG_ODDS = 3.0


@dataclass(frozen=True)
class RouteConfig:
    resolution_m: float = 0.05
    #: (P3) the clearance beyond the body the route keeps where it can, and the cost's weight.
    margin_m: float = 0.45
    cost_weight: float = 12.0
    #: (P3) the clearance beyond the body a way must have to be a way: the collision monitor's stop zone
    #: (0.05 m, lyapunov's default), which refuses any motion towards something nearer, so a gap that
    #: only just fits the body is one the robot would stop in; and a σ of the lidar's range noise
    #: (0.01 m), since the monitor also watches the raw returns.
    passage_m: float = 0.06
    #: ... except this near the start and the goal, where the body only has to fit (it is there, or
    #: its goal was checked against the exact geometry).
    ends_m: float = 0.3
    #: (P5) how far along the route the sub-goal runs ahead of the robot.
    lookahead_m: float = 1.0
    #: Half-width of the moving average that turns A*'s staircase into a curve.
    smoothing_m: float = 0.25
    #: The straight line counts as blocked when it passes closer than this to something (beyond r_b).
    line_margin_m: float = 0.25
    #: Off the route by more than this: plan again from where the robot is.
    off_route_m: float = 0.6
    #: (P8) a stalled route's stretch this close to its narrowest clearance is closed, ...
    bypass_slack_m: float = 0.1
    #: ... but never within this of the robot (it must be able to leave), ...
    bypass_keep_m: float = 0.15
    #: ... this many times per goal at most.
    max_bypasses: int = 4


@dataclass
class Grid:
    """(P1) a grid over a window: cell (i, j) is row i (y), column j (x), centre at origin + (j, i)·res + res/2.

    ``surface``: per occupied cell, the map's shape whose surface put it there, as a capsule (x1, y1, x2,
    y2, radius), one (rows, cols) layer per coordinate: a circle (x1 = x2, y1 = y2) or a wall (radius 0);
    NaN where there is none (the window's border, the scans' cells).
    (P2) measures the clearance to it, not to the cell's centre, so the grid's cells do not add their
    size to what a gap seems to allow.
    """

    x0: float
    y0: float
    resolution_m: float
    shape: tuple[int, int]
    occupied: np.ndarray = field(init=False)
    surface: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.occupied = np.zeros(self.shape, dtype=bool)
        self.surface = self._initial_surface()
        self.mark_border()

    def _initial_surface(self) -> np.ndarray:
        """No shape anywhere yet (NaN)."""
        return np.full((5, *self.shape), np.nan)

    @classmethod
    def over(cls, workspace: Workspace, resolution_m: float) -> Grid:
        cols = max(3, math.ceil((workspace.x_max - workspace.x_min) / resolution_m))
        rows = max(3, math.ceil((workspace.y_max - workspace.y_min) / resolution_m))
        return cls(workspace.x_min, workspace.y_min, resolution_m, (rows, cols))

    @cached_property
    def indices(self) -> np.ndarray:
        """The cells' (row, column) indices, as ``np.indices`` gives them (made once per grid)."""
        return np.indices(self.shape, dtype=np.int32)

    @property
    def x_max(self) -> float:
        return self.x0 + self.shape[1] * self.resolution_m

    @property
    def y_max(self) -> float:
        return self.y0 + self.shape[0] * self.resolution_m

    def mark_border(self) -> None:
        """The window's outer ring of cells is a wall (measured to its cells' centres: half a cell inside)."""
        self.occupied[0, :] = self.occupied[-1, :] = True
        self.occupied[:, 0] = self.occupied[:, -1] = True

    def cell(self, x: float, y: float) -> tuple[int, int]:
        """The (row, column) of the cell holding (x, y), clipped into the grid."""
        j = min(max(int((x - self.x0) / self.resolution_m), 0), self.shape[1] - 1)
        i = min(max(int((y - self.y0) / self.resolution_m), 0), self.shape[0] - 1)
        return i, j

    def cells(self, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, columns, inside) of world points; ``inside`` marks those within the grid."""
        j = np.floor((xs - self.x0) / self.resolution_m).astype(np.int64)
        i = np.floor((ys - self.y0) / self.resolution_m).astype(np.int64)
        inside = (i >= 0) & (i < self.shape[0]) & (j >= 0) & (j < self.shape[1])
        return i, j, inside

    def centres(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        res = self.resolution_m
        return self.x0 + (cols + 0.5) * res, self.y0 + (rows + 0.5) * res

    # -- (P1) from the map ------------------------------------------------------
    def mark_circles(self, xs: np.ndarray, ys: np.ndarray, radii: np.ndarray) -> None:
        """Occupy every cell whose centre a circle covers: one stencil per distinct radius in cells."""
        res = self.resolution_m
        ci, cj, _ = self.cells(np.asarray(xs, float), np.asarray(ys, float))
        # Offsets from the centre's cell, grown by a cell so a centre anywhere in its cell is covered.
        reach = np.ceil(np.asarray(radii, float) / res).astype(np.int64) + 1
        for k in np.unique(reach):
            group = np.flatnonzero(reach == k)
            di, dj = np.mgrid[-k : k + 1, -k : k + 1]
            rows = ci[group, None] + di.ravel()[None, :]
            cols = cj[group, None] + dj.ravel()[None, :]
            px, py = self.centres(rows, cols)
            covered = np.hypot(px - np.asarray(xs, float)[group, None], py - np.asarray(ys, float)[group, None])
            covered = covered <= np.asarray(radii, float)[group, None]
            cx, cy, r = (np.asarray(v, float)[group] for v in (xs, ys, radii))
            shapes = np.stack([cx, cy, cx, cy, r], axis=1)
            self._set(rows[covered], cols[covered], np.broadcast_to(shapes[:, None, :], (*covered.shape, 5))[covered])

    def mark_walls(self, x1: np.ndarray, y1: np.ndarray, x2: np.ndarray, y2: np.ndarray) -> None:
        """Occupy the cells a wall passes through: the segment sampled every half cell."""
        x1, y1, x2, y2 = (np.asarray(v, float) for v in (x1, y1, x2, y2))
        if not x1.size:
            return
        counts = np.ceil(np.hypot(x2 - x1, y2 - y1) / (0.5 * self.resolution_m)).astype(np.int64) + 1
        wall = np.repeat(np.arange(x1.size), counts)
        starts = np.cumsum(counts) - counts
        t = (np.arange(wall.size) - starts[wall]) / np.maximum(counts[wall] - 1, 1)
        rows, cols, inside = self.cells(x1[wall] + t * (x2 - x1)[wall], y1[wall] + t * (y2 - y1)[wall])
        walls = np.stack([x1, y1, x2, y2, np.zeros(x1.size)], axis=1)[wall]
        self._set(rows[inside], cols[inside], walls[inside])

    def _set(self, rows: np.ndarray, cols: np.ndarray, shapes: np.ndarray) -> None:
        """Occupy these cells, each by its shape (:attr:`surface`; one shared read-only is copied first)."""
        if not self.surface.flags.writeable:
            self.surface = self.surface.copy()
        inside = (rows >= 0) & (rows < self.shape[0]) & (cols >= 0) & (cols < self.shape[1])
        self.occupied[rows[inside], cols[inside]] = True
        self.surface[:, rows[inside], cols[inside]] = shapes[inside].T

    @classmethod
    def from_map(cls, obstacle_map: ObstacleMap, resolution_m: float) -> Grid:
        grid = cls.over(obstacle_map.workspace, resolution_m)
        m = obstacle_map
        if m.xs:
            grid.mark_circles(np.asarray(m.xs), np.asarray(m.ys), np.asarray(m.radii))
        grid.mark_walls(np.asarray(m.wall_x1), np.asarray(m.wall_y1), np.asarray(m.wall_x2), np.asarray(m.wall_y2))
        return grid


@dataclass
class ScanGrid(Grid):
    """(P1) from scans: log-odds evidence per cell (returns raise it, beams passing through lower it).

    ``static``: the map's occupied cells (the layered source), occupied whatever the scans say, and
    ``static_surface`` their shapes (:attr:`Grid.surface`). A cell the returns made an obstacle has no
    shape: its clearance is measured to its centre, within half a cell's diagonal of the returns.
    """

    static: np.ndarray | None = None
    static_surface: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.log_odds = np.zeros(self.shape)
        #: Cells a beam has passed through: something there now came into space seen empty (a mover).
        self.seen_free = np.zeros(self.shape, dtype=bool)
        super().__post_init__()
        #: The map's cells and their neighbours: where a return lies on a surface the map lists.
        self.static_near: np.ndarray | None = None
        if self.static is not None:
            self.occupied |= self.static
            self.static_near = _libraries()[0].binary_dilation(self.static, structure=np.ones((3, 3), dtype=bool))

    def _initial_surface(self) -> np.ndarray:
        """The static layer's shapes, shared (scan cells have no shape: NaN there in both), or none yet."""
        return super()._initial_surface() if self.static_surface is None else self.static_surface

    @classmethod
    def over_map(cls, obstacle_map: ObstacleMap, resolution_m: float) -> ScanGrid:
        """The map's grid as the static layer, to which the scans add what the map does not list. Grids over
        equal maps (a fleet's robots) share its arrays, read-only (:func:`static_layer`)."""
        grid = static_layer(obstacle_map, resolution_m)
        return cls(grid.x0, grid.y0, resolution_m, grid.shape, static=grid.occupied, static_surface=grid.surface)

    def add_scan(self, scan: LaserScan, pose: Odometry, exclude: np.ndarray | None = None) -> bool:
        """One scan taken at ``pose`` (its stamp's): misses along every beam, hits at the returns. True when
        it changed which cells are occupied (else the clearance (P2) stands as it was).

        ``exclude``: (x, y, radius) rows of bodies known otherwise (a fleet's other robots): a beam whose
        return lies on one tells nothing of the map, as if it had returned nothing in range (−inf).
        """
        res = self.resolution_m
        ranges = np.asarray(scan.ranges_m, dtype=float)
        angles = pose.theta + scan.angle_min_rad + np.arange(ranges.size) * scan.angle_increment_rad
        # Per beam, not per point along it: the same values, 360 evaluations instead of thousands.
        cos_a, sin_a = np.cos(angles), np.sin(angles)
        ox, oy = sensor_at(scan, pose)
        if exclude is not None and exclude.size:
            finite = np.isfinite(ranges)
            hx = ox + np.where(finite, ranges, 0.0) * cos_a
            hy = oy + np.where(finite, ranges, 0.0) * sin_a
            on_body = finite & inside_circles(hx, hy, exclude)
            ranges = np.where(on_body, -np.inf, ranges)
        hit = np.isfinite(ranges)
        # A beam with no return saw free space out to the range limit; one too near saw nothing.
        free_to = np.where(ranges == np.inf, scan.range_max_m, np.where(hit, ranges, 0.0))
        steps = np.arange(0.0, scan.range_max_m, res)
        along = steps[None, :] < (free_to[:, None] - res)  # stop a cell short of the return
        r = np.broadcast_to(steps[None, :], along.shape)[along]
        c, s = (np.broadcast_to(f[:, None], along.shape)[along] for f in (cos_a, sin_a))
        # Every cell this scan touches lies within its range of the sensor: only that window changes.
        reach = scan.range_max_m + res
        (i0, j0), (i1, j1) = self.cell(ox - reach, oy - reach), self.cell(ox + reach, oy + reach)
        window = (slice(i0, i1 + 1), slice(j0, j1 + 1))
        shape = (i1 + 1 - i0, j1 + 1 - j0)
        log_odds = self.log_odds[window]
        passed = _touched(shape, *self.cells(ox + r * c, oy + r * s), i0, j0)
        log_odds[passed] -= MISS
        self.seen_free[window] |= passed
        near = np.maximum(ranges[hit], scan.range_min_m)
        returns = self.cells(ox + near * cos_a[hit], oy + near * sin_a[hit])
        returned = _touched(shape, *returns, i0, j0)
        if self.static_near is not None:  # (O1): a return on the map's surface is the map's, which is exact
            returned &= ~self.static_near[window]
        log_odds[returned] += HIT
        np.clip(log_odds, -LOG_ODDS_LIMIT, LOG_ODDS_LIMIT, out=log_odds)
        occupied = log_odds >= STATIC_LOG_ODDS
        if self.static is not None:
            occupied |= self.static[window]
        before = self.occupied[window].copy()
        self.occupied[window] = occupied
        self.mark_border()
        return not np.array_equal(self.occupied[window], before)


def _touched(
    shape: tuple[int, int], rows: np.ndarray, cols: np.ndarray, inside: np.ndarray, i0: int, j0: int
) -> np.ndarray:
    """A mask over the window of ``shape`` at cell (i0, j0) of the cells (rows, cols) inside the grid: each once,
    however many beams fall in it."""
    mask = np.zeros(shape, dtype=bool)
    mask[rows[inside] - i0, cols[inside] - j0] = True
    return mask


#: The last map's static layer (map, resolution, grid): :func:`static_layer` gives it again for an equal map.
_STATIC_LAYER: list[tuple[ObstacleMap, float, Grid]] = []


def static_layer(obstacle_map: ObstacleMap, resolution_m: float) -> Grid:
    """(P1) of the map, its arrays read-only: made once for a run of equal maps (a fleet planner's robots
    all get the world's map), so N robots hold one static layer, not N (5 MB a robot on a 30 x 10 m map)."""
    for known, resolution, grid in _STATIC_LAYER:
        if resolution == resolution_m and known == obstacle_map:
            return grid
    grid = Grid.from_map(obstacle_map, resolution_m)
    grid.occupied.setflags(write=False)
    grid.surface.setflags(write=False)
    _STATIC_LAYER[:] = [(obstacle_map, resolution_m, grid)]
    return grid


def window_around(x: float, y: float, goal_x: float, goal_y: float, margin_m: float = 4.0) -> Workspace:
    """Scan mode without a known workspace: the box round robot and goal, ``margin_m`` wider on each side."""
    return Workspace(
        x_min=min(x, goal_x) - margin_m,
        x_max=max(x, goal_x) + margin_m,
        y_min=min(y, goal_y) - margin_m,
        y_max=max(y, goal_y) + margin_m,
    )


#: (P2) beyond this the clearance is the distance transform's alone (to the nearest occupied cell's centre,
#: within half a cell's diagonal of the surface): nothing the route decides looks that far.
EXACT_WITHIN_M = 0.8


def _to_shapes(x: np.ndarray, y: np.ndarray, surface: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The distance from each (x, y) to the surface of its cell's capsule (:attr:`Grid.surface`, flat
    ``cells``), m."""
    x1, y1, x2, y2, r = (surface[k].ravel()[cells] for k in range(5))
    px, py = x - x1, y - y1
    long = np.flatnonzero((x2 != x1) | (y2 != y1))  # segments; the rest are circles and points
    if long.size:
        dx, dy = x2[long] - x1[long], y2[long] - y1[long]
        t = (px[long] * dx + py[long] * dy) / (dx * dx + dy * dy)
        clip(t, 0.0, 1.0, out=t)
        px[long] -= t * dx
        py[long] -= t * dy
    return np.hypot(px, py) - r


def clearance_m(grid: Grid) -> np.ndarray:
    """(P2): per cell, the distance from its centre to the surface of the shape (:attr:`Grid.surface`)
    of its nearest occupied cell, m: 0 in occupied cells; to that cell's centre where it has no shape,
    or beyond :data:`EXACT_WITHIN_M`.

    The distance transform finds the nearest occupied cell by the cells' centres. Where two shapes are
    about as near (the middle of a gap) it may pick the one whose surface is farther; a cell whose four
    neighbours picked other cells is measured to their shapes too, and the nearest counts.
    """
    ndimage, _ = _libraries()
    rows, cols = ndimage.distance_transform_edt(~grid.occupied, return_distances=False, return_indices=True)
    n_cols = grid.shape[1]
    i, j = grid.indices
    rows -= i
    cols -= j
    cells2 = rows * rows + cols * cols  # squared distance to the nearest occupied cell, in cells
    clearance = np.sqrt(cells2) * grid.resolution_m
    rows += i
    cols += j
    owner = (rows * n_cols + cols).ravel()
    near = np.flatnonzero((cells2 <= (EXACT_WITHIN_M / grid.resolution_m) ** 2) & ~grid.occupied)
    x, y = grid.centres(*np.divmod(near, n_cols))
    exact = _to_shapes(x, y, grid.surface, owner[near])
    exact = np.where(np.isnan(exact), clearance.flat[near], exact)  # no shape: to the cell's centre
    column = near % n_cols
    x1, y1, x2 = (grid.surface[k].ravel() for k in range(3))
    mine = [key[owner[near]] for key in (x1, y1, x2)]
    at, theirs = [], []
    for step, edge in (
        (1, column == n_cols - 1),
        (-1, column == 0),
        (n_cols, near >= owner.size - n_cols),
        (-n_cols, near < n_cols),
    ):
        other = owner[np.where(edge, near, near + step)]
        # Another cell of the same shape measures the same, and one without a shape is no nearer than the
        # distance transform said: only another shape counts.
        theirs_x1 = x1[other]
        differs = np.flatnonzero(
            ~np.isnan(theirs_x1) & ((theirs_x1 != mine[0]) | (y1[other] != mine[1]) | (x2[other] != mine[2]))
        )
        at.append(differs)
        theirs.append(other[differs])
    at_all = np.concatenate(at)
    if at_all.size:  # one measure for all four; each direction's cells are distinct, so it is put back by parts
        measured = _to_shapes(x[at_all], y[at_all], grid.surface, np.concatenate(theirs))
        for cells, part in zip(at, np.split(measured, np.cumsum([a.size for a in at])[:-1]), strict=True):
            exact[cells] = np.fmin(exact[cells], part)
    clearance.flat[near] = np.maximum(exact, 0.0)
    return clearance


def route_cost(clearance: np.ndarray, robot_radius_m: float, config: RouteConfig) -> np.ndarray:
    """(P3): float32 costs for A*, ∞ where the body and the passage room beside it do not fit."""
    shortfall = np.clip((robot_radius_m + config.margin_m - clearance) / config.margin_m, 0.0, None)
    cost = 1.0 + config.cost_weight * shortfall * shortfall
    cost[clearance < robot_radius_m + config.passage_m] = np.inf
    return cost.astype(np.float32)


@dataclass(frozen=True)
class Route:
    """(P4)'s answer: the route's points (cell centres, start to goal, the goal itself last) and its length."""

    xs: np.ndarray
    ys: np.ndarray
    #: Cumulative length along the route at each point, m.
    along_m: np.ndarray
    #: The smallest clearance beyond the body along the route (the free space's narrowest point), m;
    #: None when the route has no cell between its start and goal (nothing there narrows it).
    bottleneck_m: float | None

    @property
    def length_m(self) -> float:
        return float(self.along_m[-1])


def plan_route(
    clearance: np.ndarray,
    grid: Grid,
    start: tuple[float, float],
    goal: tuple[float, float],
    robot_radius_m: float,
    config: RouteConfig,
    closed: np.ndarray | None = None,
) -> Route | None:
    """(P3)–(P4): the cheapest route from ``start`` to ``goal``, or None when there is none.

    The start and goal cells are made passable (the robot is there; the goal was checked
    against the obstacles' exact geometry): discretisation alone never refuses them. ``closed``:
    cells (P8) has closed to the route.
    """
    cost = route_cost(clearance, robot_radius_m, config)
    if closed is not None:
        cost[closed] = np.inf
    si, sj = grid.cell(*start)
    gi, gj = grid.cell(*goal)
    dearest = 1.0 + config.cost_weight
    # The robot is where it is: the free cells round it are a way out even where the body would not fit a
    # route through them (it drifted close to something), at the dearest finite cost.
    k = max(1, math.ceil(config.bypass_keep_m / grid.resolution_m))
    rows, cols = slice(max(0, si - k), si + k + 1), slice(max(0, sj - k), sj + k + 1)
    near = cost[rows, cols]
    near[np.isinf(near) & (clearance[rows, cols] > 0.0)] = dearest
    # Near the ends the body only has to fit, without the passage room (a goal beside a wall).
    k = max(1, math.ceil(config.ends_m / grid.resolution_m))
    for ci, cj in ((si, sj), (gi, gj)):
        rows, cols = slice(max(0, ci - k), ci + k + 1), slice(max(0, cj - k), cj + k + 1)
        near = cost[rows, cols]
        near[np.isinf(near) & (clearance[rows, cols] >= robot_radius_m)] = dearest
    cost[si, sj] = max(1.0, float(cost[si, sj])) if math.isfinite(cost[si, sj]) else 1.0
    cost[gi, gj] = max(1.0, float(cost[gi, gj])) if math.isfinite(cost[gi, gj]) else 1.0
    path = _libraries()[1].astar_path(cost, (si, sj), (gi, gj), allow_diagonal=True)
    if path is None:
        return None
    xs, ys = grid.centres(path[:, 0].astype(float), path[:, 1].astype(float))
    xs[0], ys[0], xs[-1], ys[-1] = start[0], start[1], goal[0], goal[1]
    inner = clearance[path[1:-1, 0], path[1:-1, 1]]
    bottleneck = float(np.min(inner)) - robot_radius_m if inner.size else None
    xs, ys = smooth_polyline(xs, ys, max(1, round(config.smoothing_m / grid.resolution_m)))
    along = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(ys)))])
    return Route(xs, ys, along, bottleneck)


def smooth_polyline(xs: np.ndarray, ys: np.ndarray, half_window: int) -> tuple[np.ndarray, np.ndarray]:
    """A moving average over 2·``half_window`` + 1 points, the ends held: A*'s 45° staircase becomes a curve.

    The average of points in free space can cut a corner by at most the window's sagitta; the field's
    repulsion and the sub-goal's line-of-sight test (P5) keep the body clear of what that cuts.
    """
    n = len(xs)
    if n < 3:
        return xs, ys
    k = min(half_window, (n - 1) // 2)
    pad_x = np.concatenate([np.full(k, xs[0]), xs, np.full(k, xs[-1])])
    pad_y = np.concatenate([np.full(k, ys[0]), ys, np.full(k, ys[-1])])
    kernel = np.full(2 * k + 1, 1.0 / (2 * k + 1))
    sx, sy = np.convolve(pad_x, kernel, mode="valid"), np.convolve(pad_y, kernel, mode="valid")
    sx[0], sy[0], sx[-1], sy[-1] = xs[0], ys[0], xs[-1], ys[-1]
    return sx, sy


def point_along(route: Route, s_m: float) -> tuple[float, float]:
    """The point ``s_m`` along the route (clamped to its ends), linearly between its points."""
    s_m = min(max(s_m, 0.0), route.length_m)
    return float(np.interp(s_m, route.along_m, route.xs)), float(np.interp(s_m, route.along_m, route.ys))


def line_clearance_m(clearance: np.ndarray, grid: Grid, a: tuple[float, float], b: tuple[float, float]) -> float:
    """The smallest grid clearance on the segment a → b (sampled every half cell)."""
    n = max(2, math.ceil(math.hypot(b[0] - a[0], b[1] - a[1]) / (0.5 * grid.resolution_m)) + 1)
    t = np.linspace(0.0, 1.0, n)
    rows, cols, inside = grid.cells(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
    if not inside.all():
        return 0.0
    return float(np.min(clearance[rows, cols]))


RouteMode = Literal["direct", "route", "unreachable"]


@dataclass(frozen=True)
class Attractor:
    """Where the field pulls this step: the goal, or a sub-goal (P5) on the route."""

    x: float
    y: float
    is_subgoal: bool
    #: (P6) when a route is engaged, else the straight distance to the goal.
    distance_to_go_m: float


class RouteGuide:
    """When to engage a route, the sub-goal along it, and when a goal is unreachable.

    The route is engaged when the straight line to the goal passes closer than the line margin
    to something, or when the field stalls; it is planned again when the grid shows it blocked
    (the scan saw something new on it) or the robot is off it, and kept to the goal (its last
    stretch is the straight line anyway; switching back and forth would jerk the heading).
    A goal inside an obstacle, or one no route reaches, makes the goal unreachable, with the reason
    in :attr:`detail`.
    """

    def __init__(self, config: RouteConfig, robot_radius_m: float) -> None:
        _libraries()  # imported now, at start-up, not in the first step that plans (0.3 s: a lockstep re-send)
        self.config = config
        self.robot_radius_m = robot_radius_m
        self.grid: Grid | None = None
        self.goal: tuple[float, float] | None = None
        self.route: Route | None = None
        #: Bumped whenever the route changes (the shell publishes it then).
        self.version = 0
        self.mode: RouteMode = "direct"
        self.detail = ""
        self.goal_overlap_m = 0.0  # > 0: the body at the goal overlaps an obstacle by this much (map)
        self._clearance: np.ndarray | None = None
        self._dirty = False  # a new grid or scan: the route is checked against the grid again
        self._occupancy_changed = False  # ... and the clearance (P2) measured again
        self._progress = 0
        self._along_m = 0.0
        #: (x, y, clearance) of the last straight line to the goal measured on this clearance grid.
        self._line_from: tuple[float, float, float] | None = None
        #: Keep-out zones' edges (x1, y1, x2, y2): walls of every grid, a scan grid's static layer.
        self.keepout: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        #: The config routes are planned with: the map's grids keep (P3)'s passage room, a scan-only grid not.
        self._plan_config = config
        #: (P8) the cells closed to this goal's routes (None: none), and how many bypasses it has had.
        self._closed: np.ndarray | None = None
        self._bypasses = 0

    # -- inputs ------------------------------------------------------------------
    def set_map(self, obstacle_map: ObstacleMap, *, learn_from_scans: bool = False) -> None:
        """The map's grid; ``learn_from_scans`` (layered): the scans then add what the map does not list."""
        res = self.config.resolution_m
        grid = ScanGrid.over_map(obstacle_map, res) if learn_from_scans else Grid.from_map(obstacle_map, res)
        self.grid = self._with_keepout(grid)
        self._plan_config = self.config
        self._dirty = self._occupancy_changed = True

    def set_window(self, workspace: Workspace) -> None:
        """Scan mode: the window the scans are gathered over (the grid starts empty but for keep-out zones)."""
        self.grid = self._with_keepout(ScanGrid.over(workspace, self.config.resolution_m))
        # (P3)'s passage room needs the map's exact surfaces: the scans' cells are measured to their centres,
        # up to 3.5 cm off, and holding a scan grid to 6 cm moved the suite's routes nearer what they avoid.
        self._plan_config = replace(self.config, passage_m=0.0)
        self._dirty = self._occupancy_changed = True

    def _with_keepout(self, grid: Grid) -> Grid:
        """``grid`` with the keep-out edges occupied (in a scan grid, for good: whatever the scans say)."""
        if self.keepout is not None:
            grid.mark_walls(*self.keepout)
            if isinstance(grid, ScanGrid):
                grid.static = grid.occupied.copy() if grid.static is None else grid.static | grid.occupied
                grid.static_surface = grid.surface.copy()
        return grid

    def add_scan(self, scan: LaserScan, pose: Odometry, exclude: np.ndarray | None = None) -> None:
        """A scan for a grid that learns from scans (``exclude``: see :meth:`ScanGrid.add_scan`)."""
        if isinstance(self.grid, ScanGrid):
            self._occupancy_changed |= self.grid.add_scan(scan, pose, exclude)
            self._dirty = True

    def static_at(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Per point: does the grid hold an obstacle seen standing still in its cell (or one next to it)?"""
        if self.grid is None:
            return np.zeros(len(xs), dtype=bool)
        rows, cols, inside = self.grid.cells(np.asarray(xs, float), np.asarray(ys, float))
        seen = np.zeros(len(rows), dtype=bool)
        occupied, (n_rows, n_cols) = self.grid.occupied, self.grid.shape
        for di in (-1, 0, 1):  # a return lies on an obstacle's surface, maybe just outside its cell
            for dj in (-1, 0, 1):
                r, c = clip(rows + di, 0, n_rows - 1), clip(cols + dj, 0, n_cols - 1)
                seen |= occupied[r, c]
        return seen & inside

    def moving_at(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Per point: is it a mover's? Not seen standing still (:meth:`static_at`), in a cell a beam had seen
        empty: a surface first seen where nothing was known yet is taken to stand still until it moves."""
        moving = ~self.static_at(xs, ys)
        grid = self.grid
        if isinstance(grid, ScanGrid) and moving.any():
            rows, cols, inside = grid.cells(np.asarray(xs, float), np.asarray(ys, float))
            r, c = clip(rows, 0, grid.shape[0] - 1), clip(cols, 0, grid.shape[1] - 1)
            moving &= grid.seen_free[r, c] & inside
        return moving

    def set_goal(self, x: float, y: float, overlap_m: float = 0.0) -> None:
        """A new goal; ``overlap_m`` > 0: the map's exact geometry puts the body at the goal into an obstacle."""
        self.goal = (x, y)
        self._line_from = None
        self.goal_overlap_m = overlap_m
        self.mode, self.detail, self.route = "direct", "", None
        self._progress = 0
        self._closed, self._bypasses = None, 0
        self.version += 1

    def reset(self) -> None:
        """A new episode (sim time back to 0): the scans seen so far are of the old one."""
        if isinstance(self.grid, ScanGrid):
            grid = self.grid
            self.grid = ScanGrid(
                grid.x0, grid.y0, grid.resolution_m, grid.shape, static=grid.static, static_surface=grid.static_surface
            )
        if self.goal is not None:
            self.set_goal(*self.goal, overlap_m=self.goal_overlap_m)
        self._dirty = self._occupancy_changed = True

    # -- per step ----------------------------------------------------------------
    def attractor(self, x: float, y: float, stamp: float, stalled: bool = False) -> Attractor:
        """The field's attractor for the robot at (x, y); updates the mode (see the class)."""
        gx, gy = self.goal if self.goal is not None else (x, y)
        direct = Attractor(gx, gy, False, math.hypot(x - gx, y - gy))
        if self.grid is None or self.goal is None or self.mode == "unreachable":
            return direct
        if self.goal_overlap_m > 0.0:
            return self._unreachable(
                direct,
                f"goal ({gx:.2f}, {gy:.2f}) is inside an obstacle: the body there would overlap it by "
                f"{self.goal_overlap_m:.2f} m",
            )
        if not self._inside_window(gx, gy):
            g = self.grid
            return self._unreachable(
                direct,
                f"goal ({gx:.2f}, {gy:.2f}) is outside the area the planner maps, "
                f"x {g.x0:.2f}..{g.x_max:.2f}, y {g.y0:.2f}..{g.y_max:.2f} m (the body must fit inside it)",
            )
        changed = self._dirty
        if changed:
            if self._occupancy_changed or self._clearance is None:
                self._clearance = clearance_m(self.grid)
                self._occupancy_changed = False
            self._line_from = None
            self._dirty = False
            if isinstance(self.grid, ScanGrid) and self._goal_cell_occupied():
                return self._unreachable(direct, f"goal ({gx:.2f}, {gy:.2f}) is inside an obstacle seen by the lidar")
        clearance = self._clearance
        assert clearance is not None
        if self.mode == "direct":
            if self._line_clear(clearance, x, y) and not stalled:
                return direct
            return self._engage(x, y, stamp, direct)
        route = self.route
        assert route is not None
        nearest = self._advance(x, y)
        off_route = math.hypot(x - route.xs[nearest], y - route.ys[nearest]) > self.config.off_route_m
        if off_route or (changed and self._blocked(route, nearest)):
            return self._engage(x, y, stamp, direct)
        return self._subgoal(x, y, nearest)

    def bypass(self, x: float, y: float) -> bool:
        """(P8): the field stalled at (x, y) on the route; True when a route round its narrowest stretch
        ahead was found (and is now the route), False when there is none or the bypasses are spent."""
        route, grid, clearance, cfg = self.route, self.grid, self._clearance, self.config
        if self.mode != "route" or route is None or grid is None or clearance is None or self.goal is None:
            return False
        if self._bypasses >= cfg.max_bypasses:
            return False
        self._advance(x, y)
        along = route.along_m
        ahead = (along > self._along_m) & (along <= self._along_m + cfg.lookahead_m)
        ahead[-1] = False  # the goal itself is never closed
        rows, cols, inside = grid.cells(route.xs[ahead], route.ys[ahead])
        rows, cols = rows[inside], cols[inside]
        if not rows.size:
            return False
        c = clearance[rows, cols]
        narrow = c <= float(np.min(c)) + cfg.bypass_slack_m
        stretch = np.zeros(grid.shape, dtype=bool)
        stretch[rows[narrow], cols[narrow]] = True
        stretch = _libraries()[0].binary_dilation(stretch, iterations=2)
        keep = math.ceil(cfg.bypass_keep_m / grid.resolution_m)
        ri, rj = grid.cell(x, y)
        stretch[max(0, ri - keep) : ri + keep + 1, max(0, rj - keep) : rj + keep + 1] = False
        closed = stretch if self._closed is None or self._closed.shape != grid.shape else self._closed | stretch
        new = plan_route(clearance, grid, (x, y), self.goal, self.robot_radius_m, self._plan_config, closed)
        if new is None:
            return False
        self._closed, self._bypasses = closed, self._bypasses + 1
        self.route, self._progress = new, 0
        self.version += 1
        return True

    def _line_clear(self, clearance: np.ndarray, x: float, y: float) -> bool:
        """The straight line to the goal keeps the line margin, or as much as its ends have (a goal by a wall)."""
        assert self.grid is not None and self.goal is not None
        ends = min(clearance[self.grid.cell(x, y)], clearance[self.grid.cell(*self.goal)])
        wanted = min(self.robot_radius_m + self.config.line_margin_m, float(ends) - self.grid.resolution_m)
        wanted = max(wanted, self.robot_radius_m)
        if self._line_from is not None:
            # (P7) Every point of the line from here is within δ (how far the robot moved) of the line
            # measured there, so its clearance is at least that one's less δ, less two cells for the
            # grid's sampling: clear without measuring again (in the open, most steps).
            x0, y0, measured = self._line_from
            if measured - math.hypot(x - x0, y - y0) - 2.0 * self.grid.resolution_m >= wanted:
                return True
        measured = line_clearance_m(clearance, self.grid, (x, y), self.goal)
        self._line_from = (x, y, measured)
        return measured >= wanted

    def _engage(self, x: float, y: float, stamp: float, direct: Attractor) -> Attractor:
        assert self.grid is not None and self._clearance is not None and self.goal is not None
        closed = self._closed if self._closed is not None and self._closed.shape == self.grid.shape else None
        cfg = self._plan_config
        route = plan_route(self._clearance, self.grid, (x, y), self.goal, self.robot_radius_m, cfg, closed)
        if route is None and closed is not None:  # (P8)'s closures are a preference: the way they shut is a way
            self._closed = None
            route = plan_route(self._clearance, self.grid, (x, y), self.goal, self.robot_radius_m, cfg)
        if route is None:
            # From the scan too at once: its grid holds only what stood still for four scans (a mover does not).
            width = 2.0 * (self.robot_radius_m + cfg.passage_m)
            return self._unreachable(
                direct,
                f"no route to the goal: every way between robot and goal narrows below {width:.2f} m "
                f"(the body's {2.0 * self.robot_radius_m:.2f} m and {cfg.passage_m:.3f} m either side)",
            )
        self.mode, self.route, self._progress = "route", route, 0
        self.version += 1
        return self._subgoal(x, y, self._advance(x, y))

    def _unreachable(self, direct: Attractor, detail: str) -> Attractor:
        if self.mode != "unreachable":
            self.mode, self.detail, self.route = "unreachable", detail, None
            self.version += 1
        return direct

    def _inside_window(self, x: float, y: float) -> bool:
        """The body at (x, y) fits inside the grid's window (its border cells are walls)."""
        g, r = self.grid, self.robot_radius_m
        assert g is not None
        return g.x0 + r <= x <= g.x_max - r and g.y0 + r <= y <= g.y_max - r

    def _goal_cell_occupied(self) -> bool:
        assert self.grid is not None and self.goal is not None
        return bool(self.grid.occupied[self.grid.cell(*self.goal)])

    def _advance(self, x: float, y: float) -> int:
        """The route segment nearest the robot, searched two look-aheads on from the last one (never back);
        :attr:`_along_m` becomes the robot's projection onto it, m along the route."""
        route = self.route
        assert route is not None
        window = int(2.0 * self.config.lookahead_m / self.config.resolution_m) + 2
        lo, hi = self._progress, min(len(route.xs) - 1, self._progress + window)
        if hi <= lo:
            self._along_m = route.length_m
            return lo
        ax, ay = route.xs[lo:hi], route.ys[lo:hi]
        dx, dy = route.xs[lo + 1 : hi + 1] - ax, route.ys[lo + 1 : hi + 1] - ay
        seg2 = np.maximum(dx * dx + dy * dy, 1e-12)
        t = clip(((x - ax) * dx + (y - ay) * dy) / seg2, 0.0, 1.0)
        d2 = (ax + t * dx - x) ** 2 + (ay + t * dy - y) ** 2
        k = int(np.argmin(d2))
        self._progress = lo + k
        self._along_m = float(route.along_m[lo + k] + t[k] * math.sqrt(seg2[k]))
        return self._progress

    def _blocked(self, route: Route, nearest: int) -> bool:
        """Something now lies on the rest of the route: a cell of it where the body no longer fits. (Not
        the passage room (P3): the scan grid's clearance wavers by centimetres as it learns a surface, and
        each re-plan from beside an obstacle would start within the ends' relaxed room.)"""
        assert self.grid is not None and self._clearance is not None
        rows, cols, _ = self.grid.cells(route.xs[nearest + 1 : -1], route.ys[nearest + 1 : -1])
        return bool(rows.size) and float(np.min(self._clearance[rows, cols])) < self.robot_radius_m

    def _subgoal(self, x: float, y: float, nearest: int) -> Attractor:
        """(P5) and (P6), from the robot's projection onto the route."""
        route = self.route
        assert route is not None and self._clearance is not None and self.grid is not None
        px, py = point_along(route, self._along_m)
        to_go = route.length_m - self._along_m + math.hypot(x - px, y - py)
        ahead = self.config.lookahead_m
        while True:  # back off until the body reaches the sub-goal in a straight line
            s_m = self._along_m + ahead
            sx, sy = point_along(route, s_m)
            if ahead <= self.config.resolution_m:
                break
            if line_clearance_m(self._clearance, self.grid, (x, y), (sx, sy)) >= self.robot_radius_m:
                break
            ahead *= 0.7
        if s_m >= route.length_m:
            return Attractor(float(route.xs[-1]), float(route.ys[-1]), False, to_go)
        return Attractor(sx, sy, True, to_go)
