"""``apfnav report FILE.rrd|FILE.mcap --out DIR``: static PNGs of a recorded run, for READMEs and papers.

Reads the recording back with ``rerun.chunk.RrdReader`` (no viewer; a bag goes through the Rerun
bridge first) and draws with matplotlib:

- ``trajectory.png``: the map (circles, walls, bounds), the planner's route(s) and sub-goals, the
  movers' tracks, each robot's path with its start, goal and final body (a fleet: one colour and
  label per robot);
- ``errors.png``: the controller errors d, α, ψ and the Lyapunov value V (the source paper's Fig. 10);
- ``velocities.png``: the commands v and ω with the speed limits dashed (Fig. 11); in a fleet's
  report one line per robot in each panel, so its v panel is the per-robot speed panel.

Every title names the scenario, the profile and the outcome, from what the recording carries
(:func:`run_info`, :func:`profile_of`): the outcome from the run summary's event; the scenario and
the profile from the recording's properties, which the bridge writes (``rr.send_recording_name``,
``rr.send_property("apfnav", rr.AnyValues(profile=...))``). A recording without them falls back: the
name from a bag's scenario.toml, ``--title`` or the file's stem; the profile deduced from the route
entities only the smooth profile logs. Figures without data are left out, never drawn empty; keep-out and speed
zones are filled under the paths (:func:`draw_zones`).

``main`` prints the paths it wrote, one per line, on stdout; an error is one line on stderr and exit
status 2, also for a recording with nothing to draw (no figure is then written).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import tempfile
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import rerun as rr

from apfnav.services.rerun_bridge.core import TIMELINE

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

#: ψ is drawn only where |ψ| reaches this, rad; below it everywhere, the panel is left out (see :func:`psi_series`).
PSI_MEANINGFUL_RAD = 1e-6
#: Where d (robot to p_des) is below this, m, β = atan2(Δ_y, Δ_x) and so ψ are undefined: ψ is masked there.
D_UNDEFINED_M = 1e-6
#: Sub-goals are marked on the map at most once per this many sim seconds.
SUBGOAL_EVERY_S = 1.0
DPI = 110
UNKNOWN_PROFILE = "profile unknown"

_RUN_OVER = re.compile(r"run over: (?P<outcome>\w+) \((?P<detail>.*)\); time to goal (?P<ttg>\S+) s")
#: ``scenario <name>`` opening a ``run/...`` text or after a ``; `` (the summary line's tail), should the bridge log it.
_SCENARIO = re.compile(r"(?:^|; )scenario (?P<name>[\w.+-]+)")
#: ``profile smooth|paper`` in any event text, should the bridge or a service log it.
_PROFILE = re.compile(r"\bprofile (?P<name>smooth|paper)\b")


@dataclass(frozen=True)
class Event:
    """One ``events`` text: its entity (``events`` or a fleet robot's ``events/<name>``) and sim time."""

    entity: str
    time_s: float
    text: str


@dataclass
class Recording:
    """The columns of a recording that the report and the tests read, by entity path (no leading /)."""

    scalars: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # path -> (t_s, value)
    positions: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # path -> (t_s, Nx2)
    static_points: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # path -> (xy, radii)
    strips: dict[str, list[np.ndarray]] = field(default_factory=dict)  # path -> last logged strips
    rows: dict[str, int] = field(default_factory=dict)
    timelines: dict[str, set[str]] = field(default_factory=dict)
    texts: list[str] = field(default_factory=list)
    #: Every version of a timed line strip (a route re-planned), in time order: path -> [(t_s, strips)].
    timed_strips: dict[str, list[tuple[float, list[np.ndarray]]]] = field(default_factory=dict)
    #: The last radius a timed point entity was logged with (the robot's body, a mover's), m.
    point_radii: dict[str, float] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    #: The scenario's name from a bag's scenario.toml (None for a .rrd: its properties name it).
    scenario: str | None = None
    #: The recording's text properties (``/__properties``): ``name`` (``rr.send_recording_name``) and
    #: ``send_property`` values such as ``profile`` (the bridge writes both).
    properties: dict[str, str] = field(default_factory=dict)


def _column(batch: pa.RecordBatch, suffix: str) -> pa.Array | None:
    for name in batch.schema.names:
        if name.endswith(suffix):
            return batch.column(name)
    return None


def _read_properties(batch: pa.RecordBatch, into: dict[str, str]) -> None:
    for name in batch.schema.names:
        if name.startswith("rerun.") or name in ("log_time", TIMELINE):
            continue
        last = batch.column(name).to_pylist()[-1]
        if isinstance(last, list):
            last = last[0] if last else None
        if isinstance(last, str):
            into[name.rsplit(":", 1)[-1]] = last


def read_recording(path: Path) -> Recording:
    """Everything of a .rrd that apfnav logs, as numpy arrays, each timed entity sorted by sim time."""
    rec = Recording()
    scalars: dict[str, list] = defaultdict(list)
    positions: dict[str, list] = defaultdict(list)
    timed_strips: dict[str, list] = defaultdict(list)
    radii_at: dict[str, list] = defaultdict(list)
    for chunk in rr.chunk.RrdReader(str(path)).stream():
        entity = chunk.entity_path.lstrip("/")
        batch = chunk.to_record_batch()
        rec.rows[entity] = rec.rows.get(entity, 0) + chunk.num_rows
        if entity.startswith("__properties"):
            _read_properties(batch, rec.properties)
            continue
        rec.timelines.setdefault(entity, set()).update(n for n in batch.schema.names if n == TIMELINE)
        times = batch.column(TIMELINE).cast(pa.int64()).to_numpy() / 1e9 if TIMELINE in batch.schema.names else None
        if (col := _column(batch, "Scalars:scalars")) is not None and times is not None:
            values = [v[0] if v else np.nan for v in col.to_pylist()]
            scalars[entity].extend(zip(times, values, strict=True))
        if (col := _column(batch, "Points2D:positions")) is not None:
            points = col.to_pylist()
            radii = _column(batch, "Points2D:radii")
            radii_rows = radii.to_pylist() if radii is not None else [None] * len(points)
            if times is None:
                xy = np.array(points[-1] or [], dtype=float).reshape(-1, 2)
                rad = np.array(radii_rows[-1] or [], dtype=float)
                rec.static_points[entity] = (xy, rad)
            else:
                positions[entity].extend((t, p[0]) for t, p in zip(times, points, strict=True) if p)
                radii_at[entity].extend((t, r[0]) for t, r in zip(times, radii_rows, strict=True) if r)
        if (col := _column(batch, "LineStrips2D:strips")) is not None:
            rows = col.to_pylist()
            if rows[-1]:
                rec.strips[entity] = [np.array(s, dtype=float) for s in rows[-1]]
            if times is not None:
                for t, row in zip(times, rows, strict=True):
                    if row:
                        timed_strips[entity].append((float(t), [np.array(s, dtype=float) for s in row]))
        if (col := _column(batch, "TextLog:text")) is not None:
            for i, row in enumerate(col.to_pylist()):
                for text in row or []:
                    rec.texts.append(text)
                    rec.events.append(Event(entity, float(times[i]) if times is not None else 0.0, text))
    for entity, rows in scalars.items():
        rows.sort(key=lambda r: r[0])
        rec.scalars[entity] = (np.array([r[0] for r in rows]), np.array([r[1] for r in rows]))
    for entity, rows in positions.items():
        rows.sort(key=lambda r: r[0])
        rec.positions[entity] = (np.array([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=float))
    for entity, rows in timed_strips.items():
        rec.timed_strips[entity] = sorted(rows, key=lambda r: r[0])
    for entity, rows in radii_at.items():
        rec.point_radii[entity] = float(max(rows, key=lambda r: r[0])[1])
    rec.events.sort(key=lambda e: e.time_s)
    return rec


# -- what the run was -------------------------------------------------------------------------
@dataclass(frozen=True)
class Outcome:
    """A run summary as the bridge logs it (``run over: <outcome> (<detail>); time to goal <t> s``)."""

    outcome: str
    detail: str
    time_to_goal_s: float | None

    def text(self) -> str:
        """``reached in 21.08 s``, ``stalled``."""
        return f"{self.outcome} in {self.time_to_goal_s:.2f} s" if self.time_to_goal_s is not None else self.outcome


def parse_summary_text(text: str) -> Outcome | None:
    """The outcome in one ``run over: ...`` event text (None: not a summary line)."""
    match = _RUN_OVER.search(text)
    if match is None:
        return None
    try:
        ttg: float | None = float(match["ttg"])
    except ValueError:
        ttg = None  # "None": the goal was not reached
    return Outcome(match["outcome"], match["detail"], ttg if ttg is not None and math.isfinite(ttg) else None)


@dataclass(frozen=True)
class RunInfo:
    """What the titles say: the scenario's name, the profile (or ``profile unknown``) and the outcome."""

    scenario: str
    profile: str | None
    outcome: Outcome | None
    #: A fleet's robots' own outcomes, by name (empty for one robot).
    robot_outcomes: dict[str, Outcome] = field(default_factory=dict)

    def subtitle(self) -> str:
        """``smooth profile · reached in 21.08 s``; what is not in the recording says so."""
        profile = f"{self.profile} profile" if self.profile else UNKNOWN_PROFILE
        return f"{profile} · {self.outcome.text() if self.outcome else 'outcome unknown'}"

    def title(self, what: str) -> str:
        """Two lines: ``<scenario>: <what>`` over :meth:`subtitle`."""
        return f"{self.scenario}: {what}\n{self.subtitle()}"


def robot_names(rec: Recording) -> list[str]:
    """The robots a recording has positions of: ``[""]`` for one robot (``world/robot``), else a fleet's names
    (``world/robots/<name>/robot``), sorted; empty when it has none."""
    if "world/robot" in rec.positions:
        return [""]
    names = {e.split("/")[2] for e in rec.positions if e.startswith("world/robots/") and e.endswith("/robot")}
    return sorted(n for n in names if f"world/robots/{n}/robot" in rec.positions)


def plotted_robots(rec: Recording) -> list[str]:
    """The robots a recording has controller plots of (``plots/v`` etc.): ``""`` for one robot, else names."""
    names = set()
    for entity in rec.scalars:
        parts = entity.split("/")
        if parts[0] != "plots" or parts[1] == "quality":
            continue
        names.add("" if len(parts) == 2 else parts[1])
    return sorted(names)


def world_entity(robot: str, leaf: str) -> str:
    """``world/<leaf>`` of one robot: its own for a fleet's (``world/robots/<name>/<leaf>``)."""
    return f"world/{leaf}" if not robot else f"world/robots/{robot}/{leaf}"


def plot_entity(robot: str, leaf: str) -> str:
    """``plots/<leaf>`` of one robot: ``plots/<name>/<leaf>`` for a fleet's."""
    return f"plots/{leaf}" if not robot else f"plots/{robot}/{leaf}"


def profile_of(rec: Recording) -> str | None:
    """The profile the run's planner used, from what the recording carries (None: it does not tell).

    In this order: the recording's ``profile`` property (the bridge writes it when told the profile:
    ``apfnav run`` tells it); an event that names it (``profile smooth|paper``). Else it is deduced from the route
    fields: only the ``smooth`` profile plans routes, and its every desired pose carries a route mode,
    which the bridge logs as ``world/subgoal`` (a point, or a Clear while the field pulls at the goal)
    and ``world/route``; any such entity means ``smooth``. Desired poses (``world/desired_pose``) with
    none of them mean a planner without routes: ``paper``, the only other profile. No desired poses at
    all: None (``profile unknown``), never a guess.
    """
    if rec.properties.get("profile"):
        return rec.properties["profile"]
    for event in reversed(rec.events):
        if (match := _PROFILE.search(event.text)) is not None:
            return match["name"]
    entities = list(rec.rows)
    if any(e.startswith("world/") and e.rsplit("/", 1)[-1] in ("subgoal", "route") for e in entities):
        return "smooth"
    if any(e.startswith("world/") and e.endswith("desired_pose") for e in entities):
        return "paper"
    return None


def run_info(rec: Recording, title: str | None = None, fallback: str | None = None) -> RunInfo:
    """The titles' facts.

    The scenario's name: ``title`` (``--title``) if given; else the one the recording carries: its
    ``scenario`` or ``name`` property, a bag's scenario.toml, a ``; scenario <name>`` in a summary event
    or a ``scenario <name>`` opening a ``run/...`` text; else ``fallback`` (the file's stem, from
    :func:`main`). The outcome: the last world summary's (``events``), a fleet's robots' their own
    (``events/<name>``); None without one (``outcome unknown``). :func:`profile_of`: the profile.
    """
    scenario = rec.properties.get("scenario") or rec.properties.get("name") or rec.scenario
    outcome: Outcome | None = None
    robots: dict[str, Outcome] = {}
    for event in rec.events:
        summary = parse_summary_text(event.text)
        if scenario is None and (summary is not None or event.entity == "run" or event.entity.startswith("run/")):
            if (match := _SCENARIO.search(event.text)) is not None:
                scenario = match["name"]
        if summary is None:
            continue
        if event.entity == "events":
            outcome = summary
        elif event.entity.startswith("events/"):
            robots[event.entity.removeprefix("events/")] = summary
    return RunInfo(title or scenario or fallback or "run", profile_of(rec), outcome, robots)


def speed_limits() -> tuple[float, float]:
    """(v_max m/s, ω_max rad/s) drawn on the command panels: the sim's (SimConfig, the TurtleBot3 Waffle
    Pi's 0.26 m/s and 1.82 rad/s). A recording does not carry the limits a run used; should it one day,
    read them here."""
    from apfnav.services.sim.core import SimConfig

    config = SimConfig()
    return config.v_max_mps, config.omega_max_rad_s


def psi_series(t: np.ndarray, d: np.ndarray, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """ψ where it means something, masked (NaN) elsewhere; None when it means nothing anywhere.

    Rule. ψ = wrap(β − φ_des) with β = atan2(Δ_y, Δ_x), Δ = p_des − p (docs/contract/equations.md, (L1)).
    In this stack d is the distance to the APF's desired pose one control period ahead, not to the goal
    (it stays below ~7 mm all run), and the point-mass step puts p_des on the force's direction, which
    is φ_des: β = φ_des and ψ ≡ 0 up to rounding (~1e-12 rad); it is not a "heading error at the goal".
    So: ψ is undefined, hence masked, where d < :data:`D_UNDEFINED_M` (p_des on the robot: β has no
    direction; the controller then reports ψ = 0); and it is drawn only if |ψ| reaches
    :data:`PSI_MEANINGFUL_RAD` somewhere (a target pose not ahead along φ_des, e.g. a fixed goal pose):
    otherwise None, and the figure leaves the panel out and says why.
    """
    n = min(len(t), len(d), len(psi))
    if n == 0:
        return None
    t, d, psi = t[:n], d[:n], psi[:n].astype(float).copy()
    psi[~(np.isfinite(d) & (d >= D_UNDEFINED_M))] = np.nan
    with np.errstate(invalid="ignore"):
        if not np.any(np.abs(psi) >= PSI_MEANINGFUL_RAD):
            return None
    return t, psi


# -- drawing --------------------------------------------------------------------------------------
def _style() -> dict:
    return {
        "font.size": 10,
        "axes.titlesize": 11,
        "axes.labelsize": 10,
        "legend.fontsize": 9,
        "xtick.labelsize": 9,
        "ytick.labelsize": 9,
        "axes.spines.top": False,
        "axes.spines.right": False,
    }


def robot_colors(robots: list[str]) -> dict[str, tuple]:
    """One colour per robot (tab10, tab20 beyond ten); one robot is tab:blue."""
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if len(robots) <= 10 else "tab20"]
    return {robot: cmap(i % cmap.N) for i, robot in enumerate(robots)}


def _robot_label(robot: str, info: RunInfo) -> str:
    own = info.robot_outcomes.get(robot)
    return f"{robot} ({own.text()})" if own is not None else robot


#: How each kind of zone the bridge logs is filled: (entity prefix, face, edge, legend label).
ZONE_STYLES = (
    ("world/keepout/", "#f2b8b5", "#c0392b", "keep-out zone"),
    ("world/speed_zones/", "#fde3a7", "#d68910", "speed zone"),
)


def draw_zones(ax: Axes, rec: Recording) -> list:
    """The scenario's keep-out and speed zones (``world/keepout/<i>``, ``world/speed_zones/<i>``, closed
    line strips), filled under the paths; one legend handle per kind drawn."""
    from matplotlib.patches import Patch, Polygon

    handles = []
    for prefix, face, edge, label in ZONE_STYLES:
        rings = [ring for entity, strips in sorted(rec.strips.items()) if entity.startswith(prefix) for ring in strips]
        for ring in rings:
            if len(ring) >= 3:
                ax.add_patch(Polygon(ring[:, :2], closed=True, facecolor=face, edgecolor=edge, alpha=0.6, zorder=0.5))
        if rings:
            handles.append(Patch(facecolor=face, edgecolor=edge, alpha=0.6, label=label))
    return handles


def _walls(rec: Recording) -> list[np.ndarray]:
    """The map's walls: ``world/walls``, or the first fleet robot's copy (each robot logs the same map)."""
    for entity in sorted(rec.strips):
        if entity == "world/walls" or (entity.startswith("world/robots/") and entity.endswith("/walls")):
            return rec.strips[entity]
    return []


def _workspace(rec: Recording) -> tuple[float, float, float, float] | None:
    points = [s for s in rec.strips.get("world/bounds", []) if len(s)]
    if not points:
        return None
    xy = np.concatenate(points)
    return float(xy[:, 0].min()), float(xy[:, 0].max()), float(xy[:, 1].min()), float(xy[:, 1].max())


def _every(t: np.ndarray, spacing_s: float) -> np.ndarray:
    """Indices of ``t`` at most one per ``spacing_s`` (the first of each interval)."""
    if not len(t):
        return np.array([], dtype=int)
    keep, last = [], -math.inf
    for i, ti in enumerate(t):
        if ti - last >= spacing_s - 1e-9:
            keep.append(i)
            last = ti
    return np.array(keep, dtype=int)


def _index_key(entity: str) -> tuple[int, str]:
    leaf = entity.rsplit("/", 1)[-1]
    return (int(leaf), leaf) if leaf.isdigit() else (1 << 30, leaf)


def closest_approach(
    t_mover: np.ndarray, track: np.ndarray, t_robot: np.ndarray, xy_robot: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray, float] | None:
    """(t, mover's xy, robot's xy, centre distance) where a mover came closest to a robot, over the
    mover's samples within the robot's time span (its position interpolated there); None without overlap."""
    if len(t_robot) == 0 or len(t_mover) == 0:
        return None
    inside = (t_mover >= t_robot[0]) & (t_mover <= t_robot[-1])
    if not np.any(inside):
        return None
    t, mover = t_mover[inside], track[inside]
    robot = np.stack([np.interp(t, t_robot, xy_robot[:, 0]), np.interp(t, t_robot, xy_robot[:, 1])], axis=1)
    distance = np.hypot(*(mover - robot).T)
    i = int(np.argmin(distance))
    return float(t[i]), mover[i], robot[i], float(distance[i])


def _trajectory_axes(bounds: tuple[float, float, float, float] | None) -> tuple[Figure, Axes]:
    """A figure sized to the workspace's aspect (5 in tall, 3 to 9 in wide, room on the right for the legend)."""
    import matplotlib.pyplot as plt

    if bounds is not None:
        width, height = bounds[1] - bounds[0], bounds[3] - bounds[2]
    else:
        width = height = 1.0
    ax_h = 5.0
    ax_w = min(9.0, max(3.0, ax_h * width / height))
    return plt.subplots(figsize=(ax_w + 2.6, ax_h + 0.6))


def _draw_bounds(ax: Axes, bounds: tuple[float, float, float, float] | None) -> None:
    """The workspace's frame (black rectangle), the axes' limits a 3 % margin around it."""
    import matplotlib.pyplot as plt

    if bounds is None:
        return
    x0, x1, y0, y1 = bounds
    ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="black", linewidth=1.0))
    margin = 0.03 * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - margin, x1 + margin)
    ax.set_ylim(y0 - margin, y1 + margin)


def _draw_obstacles(ax: Axes, rec: Recording) -> list:
    """The circular obstacles (translucent red discs); their legend handle if any was drawn."""
    from matplotlib.patches import Circle, Patch

    if "world/obstacles" not in rec.static_points:
        return []
    xy, radii = rec.static_points["world/obstacles"]
    drawn = 0
    for (x, y), r in zip(xy, radii, strict=False):
        if np.isfinite(x) and r > 0:
            ax.add_patch(Circle((x, y), r, facecolor="#d9534f", edgecolor="#8b1a1a", alpha=0.55, linewidth=0.8))
            drawn += 1
    return [Patch(facecolor="#d9534f", edgecolor="#8b1a1a", alpha=0.55, label="obstacles")] if drawn else []


def _draw_walls(ax: Axes, rec: Recording) -> list:
    """The map's walls (thick grey strips); their legend handle if there are any."""
    from matplotlib.lines import Line2D

    walls = _walls(rec)
    for strip in walls:
        ax.plot(strip[:, 0], strip[:, 1], color="dimgray", linewidth=3.5, solid_capstyle="butt")
    return [Line2D([], [], color="dimgray", linewidth=3.5, label="walls")] if walls else []


def _ring_handle(color: str | tuple, label: str) -> Line2D:
    """A legend key for a body drawn as a ring: an open circle in ``color``."""
    from matplotlib.lines import Line2D

    return Line2D([], [], marker="o", linestyle="", markersize=10, markerfacecolor="none", color=color, label=label)


def _nearest_robot(
    rec: Recording, robots: list[str], t_mover: np.ndarray, track: np.ndarray
) -> tuple[tuple[float, np.ndarray, np.ndarray, float], str] | None:
    """The :func:`closest_approach` of a mover to the robot it came closest to, with that robot's name."""
    return min(
        (
            (approach, robot)
            for robot in robots
            if (approach := closest_approach(t_mover, track, *rec.positions[world_entity(robot, "robot")]))
        ),
        key=lambda a: a[0][3],
        default=None,
    )


def _draw_mover(ax: Axes, rec: Recording, entity: str, robots: list[str], colors: dict[str, tuple]) -> None:
    """One mover's track (dotted orange) and, at its closest approach to a robot, both bodies and the time."""
    from matplotlib.patches import Circle

    t_mover, track = rec.positions[entity]
    ax.plot(track[:, 0], track[:, 1], ":", color="tab:orange", linewidth=1.5, zorder=2)
    nearest = _nearest_robot(rec, robots, t_mover, track)
    if nearest is None:
        return
    (t_near, mover_xy, robot_xy, _), robot = nearest
    radius = rec.point_radii.get(entity, 0.0)
    if radius > 0:
        ax.add_patch(Circle(tuple(mover_xy), radius, facecolor="tab:orange", alpha=0.4, edgecolor="darkorange"))
    body = rec.point_radii.get(world_entity(robot, "robot"), 0.0)
    if body > 0:
        ax.add_patch(Circle(tuple(robot_xy), body, fill=False, edgecolor=colors.get(robot, "tab:blue"), linestyle="--"))
    ax.text(
        mover_xy[0] + radius + 0.06, mover_xy[1], f"t = {t_near:.1f} s", fontsize=8, color="darkorange", va="center"
    )


def _draw_movers(ax: Axes, rec: Recording, robots: list[str], colors: dict[str, tuple]) -> list:
    """Every mover (:func:`_draw_mover`, in index order); their legend handles if there are any."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    movers = sorted((e for e in rec.positions if e.startswith("world/movers/")), key=_index_key)
    for entity in movers:
        _draw_mover(ax, rec, entity, robots, colors)
    if not movers:
        return []
    return [
        Line2D([], [], linestyle=":", color="tab:orange", linewidth=1.5, label="movers' tracks"),
        Patch(facecolor="tab:orange", alpha=0.4, edgecolor="darkorange", label="mover at the closest approach"),
        _ring_handle("gray", "robot at that time (dashed)"),
    ]


def _draw_route(ax: Axes, rec: Recording, robot: str) -> bool:
    """One robot's planned routes (purple: the last plan solid, earlier ones dashed); whether it has any."""
    versions = rec.timed_strips.get(world_entity(robot, "route"), [])
    for i, (_, strips) in enumerate(versions):
        last = i == len(versions) - 1
        for strip in strips:
            ax.plot(
                strip[:, 0],
                strip[:, 1],
                color="#9467bd",
                linewidth=2.2 if last else 1.0,
                linestyle="-" if last else "--",
                alpha=0.75 if last else 0.45,
                zorder=2,
            )
    return bool(versions)


def _draw_subgoals(ax: Axes, rec: Recording, robot: str) -> bool:
    """One robot's sub-goals (dark purple crosses, at most one per ``SUBGOAL_EVERY_S``); whether it has any."""
    if world_entity(robot, "subgoal") not in rec.positions:
        return False
    t_sub, sub = rec.positions[world_entity(robot, "subgoal")]
    keep = _every(t_sub, SUBGOAL_EVERY_S)
    ax.plot(sub[keep, 0], sub[keep, 1], "x", color="#6a3d9a", markersize=5, markeredgewidth=1.2, zorder=3)
    return True


def _draw_routes(ax: Axes, rec: Recording, robots: list[str]) -> list:
    """Each robot's routes and sub-goals, robot by robot; the legend handles of what was drawn."""
    from matplotlib.lines import Line2D

    route_drawn = subgoal_drawn = False
    for robot in robots:
        route_drawn = _draw_route(ax, rec, robot) or route_drawn
        subgoal_drawn = _draw_subgoals(ax, rec, robot) or subgoal_drawn
    handles: list = []
    if route_drawn:
        n_plans = max(len(rec.timed_strips.get(world_entity(r, "route"), [])) for r in robots)
        what = "route" if n_plans == 1 else "route (last plan; earlier dashed)"
        handles.append(Line2D([], [], color="#9467bd", linewidth=2.2, alpha=0.75, label=what))
    if subgoal_drawn:
        handles.append(
            Line2D([], [], marker="x", linestyle="", color="#6a3d9a", label=f"sub-goal (every {SUBGOAL_EVERY_S:g} s)")
        )
    return handles


def _draw_robot(ax: Axes, rec: Recording, robot: str, color: str | tuple, fleet: bool) -> None:
    """One robot's path, its start (dot), its final body (ring) and its goal (star; green for a lone robot)."""
    from matplotlib.patches import Circle

    _, xy = rec.positions[world_entity(robot, "robot")]
    radius = rec.point_radii.get(world_entity(robot, "robot"), 0.0)
    ax.plot(xy[:, 0], xy[:, 1], color=color, linewidth=1.8, zorder=4)
    ax.plot(*xy[0], "o", color=color, markersize=6, markeredgecolor="white", markeredgewidth=0.8, zorder=7)
    if radius > 0:
        ax.add_patch(Circle(tuple(xy[-1]), radius, fill=False, edgecolor=color, linewidth=1.2, zorder=5))
    goal = world_entity(robot, "goal")
    if goal in rec.positions:
        ax.plot(
            *rec.positions[goal][1][-1],
            "*",
            color=color if fleet else "tab:green",
            markersize=15,
            markeredgecolor="black",
            markeredgewidth=0.6,
            zorder=6,
        )


def _draw_robots(ax: Axes, rec: Recording, robots: list[str], colors: dict[str, tuple], info: RunInfo) -> list:
    """Every robot (:func:`_draw_robot`); one legend handle per robot's path, labelled with its outcome."""
    from matplotlib.lines import Line2D

    handles: list = []
    for robot in robots:
        color = colors.get(robot, "tab:blue")
        _draw_robot(ax, rec, robot, color, len(robots) > 1)
        label = "robot path" if not robot else _robot_label(robot, info)
        handles.append(Line2D([], [], color=color, linewidth=1.8, label=label))
    return handles


def _marker_handles(fleet: bool) -> list:
    """The legend keys of the robots' markers: start, goal and body at the end (black in a fleet)."""
    from matplotlib.lines import Line2D

    marker = "black" if fleet else "tab:blue"
    return [
        Line2D([], [], marker="o", linestyle="", color=marker, label="start"),
        Line2D(
            [],
            [],
            marker="*",
            linestyle="",
            markersize=12,
            markeredgecolor="black",
            markeredgewidth=0.6,
            color="white" if fleet else "tab:green",
            label="goal",
        ),
        _ring_handle(marker, "body at the end"),
    ]


def trajectory_figure(rec: Recording, info: RunInfo) -> Figure:
    """The map, the route(s) and sub-goals, the movers' tracks and every robot's path, start, goal and
    final body; equal aspect, the legend outside the axes (right). Needs :func:`robot_names` non-empty."""
    robots = robot_names(rec)
    bounds = _workspace(rec)
    fig, ax = _trajectory_axes(bounds)
    colors = robot_colors(robots) if len(robots) > 1 else {"": "tab:blue"}
    _draw_bounds(ax, bounds)
    handles: list = []
    handles += draw_zones(ax, rec)
    handles += _draw_obstacles(ax, rec)
    handles += _draw_walls(ax, rec)
    handles += _draw_movers(ax, rec, robots, colors)
    handles += _draw_routes(ax, rec, robots)
    handles += _draw_robots(ax, rec, robots, colors, info)
    handles += _marker_handles(len(robots) > 1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.25, linewidth=0.6)
    ax.set_title(info.title("trajectory"), loc="left")
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False)
    return fig


def _time_axes(fig: Figure, n: int) -> list[Axes]:
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(alpha=0.3, linewidth=0.6)
    axes[-1].set_xlabel("sim time [s]")
    return list(axes)


def _series(rec: Recording, robot: str, leaf: str) -> tuple[np.ndarray, np.ndarray] | None:
    series = rec.scalars.get(plot_entity(robot, leaf))
    return series if series is not None and len(series[0]) else None


def _legend_right(ax: Axes, handles: list | None = None) -> None:
    h, _ = ax.get_legend_handles_labels()
    if handles or h:
        ax.legend(
            handles=handles or None, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False
        )


def _goal_line(axes: Iterable[Axes], info: RunInfo, robots: list[str]) -> None:
    """One robot's goal-reached time as a dotted vertical line in every panel (a fleet's would crowd them)."""
    if robots != [""] or info.outcome is None or info.outcome.time_to_goal_s is None:
        return
    for i, ax in enumerate(axes):
        ax.axvline(
            info.outcome.time_to_goal_s,
            color="gray",
            linestyle=":",
            linewidth=1.0,
            label=f"goal reached ({info.outcome.time_to_goal_s:.2f} s)" if i == 0 else None,
        )


def coincident_groups(series: dict[str, tuple[np.ndarray, np.ndarray]], rel_tol: float = 5e-3) -> list[list[str]]:
    """The robots whose lines (nearly) coincide in one panel: the same times, and 99 % of the values within
    ``rel_tol`` of the panel's range of the first's (a line is about that wide). Groups of two or more,
    in the order given: a fleet's figure names them, since only the last-drawn line of a group shows."""
    values = [v for _, v in series.values() if len(v) and np.any(np.isfinite(v))]
    if not values:
        return []
    span = float(np.nanmax([np.nanmax(v) for v in values]) - np.nanmin([np.nanmin(v) for v in values]))
    tol = max(rel_tol * span, 1e-12)
    groups: list[list[str]] = []
    for robot, (t, v) in series.items():
        for group in groups:
            t0, v0 = series[group[0]]
            if len(t0) == len(t) and np.allclose(t0, t):
                gap = np.abs(np.nan_to_num(v - v0, nan=0.0))
                if len(gap) and float(np.quantile(gap, 0.99)) <= tol:
                    group.append(robot)
                    break
        else:
            groups.append([robot])
    return [g for g in groups if len(g) > 1]


def _coincidence_note(panels: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]], symbols: dict[str, str]) -> str:
    parts = [
        f"{symbols[leaf]}: " + "; ".join(" = ".join(group) for group in groups)
        for leaf, by_robot in panels.items()
        if len(by_robot) > 1 and (groups := coincident_groups(by_robot))
    ]
    return "lines that (nearly) coincide, the last drawn on top: " + ", ".join(parts) if parts else ""


def _draw_panels(
    axes: list[Axes],
    panels: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]],
    colors: dict[str, tuple | str],
) -> None:
    for ax, by_robot in zip(axes, panels.values(), strict=True):
        for robot, (t, value) in by_robot.items():
            ax.plot(t, value, color=colors.get(robot, "tab:blue"), linewidth=1.1)


def _footnote(fig: Figure, notes: list[str]) -> None:
    notes = [n for n in notes if n]
    if notes:
        fig.text(0.01, 0.0, "\n".join(notes), fontsize=8, color="dimgray", va="top", wrap=True)


def errors_figure(rec: Recording, info: RunInfo) -> Figure | None:
    """d, α, ψ (see :func:`psi_series`) and V over sim time, one line per robot; None without any of them.

    d is drawn in mm when it stays under 0.1 m (it is the distance to a p_des one step ahead)."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    robots = plotted_robots(rec)
    colors = robot_colors(robots) if len(robots) > 1 else {"": "tab:blue"}
    panels: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    for leaf in ("d", "alpha", "psi", "lyapunov_V"):
        by_robot = {}
        for robot in robots:
            series = _series(rec, robot, leaf)
            if leaf == "psi" and series is not None:
                d = _series(rec, robot, "d")
                same_rows = d is not None and np.array_equal(d[0], series[0])
                series = psi_series(series[0], d[1], series[1]) if same_rows else None
            if series is not None:
                by_robot[robot] = series
        if by_robot:
            panels[leaf] = by_robot
    if not panels:
        return None
    d_max = max((float(np.nanmax(np.abs(v))) for _, v in panels.get("d", {}).values()), default=0.0)
    d_scale, d_unit = (1e3, "mm") if d_max < 0.1 else (1.0, "m")
    if "d" in panels:
        panels["d"] = {robot: (t, v * d_scale) for robot, (t, v) in panels["d"].items()}
    labels = {"d": f"d [{d_unit}]", "alpha": "α [rad]", "psi": "ψ [rad]", "lyapunov_V": "V [–]"}
    fig = plt.figure(figsize=(8.0, 1.75 * len(panels) + 1.0))
    axes = _time_axes(fig, len(panels))
    _draw_panels(axes, panels, colors)
    for ax, leaf in zip(axes, panels, strict=True):
        ax.set_ylabel(labels[leaf])
    _goal_line(axes, info, robots)
    axes[0].set_title(info.title("controller errors and Lyapunov value (paper Fig. 10)"), loc="left")
    handles = [Line2D([], [], color=colors[r], label=_robot_label(r, info)) for r in robots if r]
    _legend_right(axes[0], handles + axes[0].get_legend_handles_labels()[0] if handles else None)
    notes = ["d: from the robot to the APF's desired pose p_des, one control period ahead; V = ½(q1 d² + α² + q2 ψ²)"]
    if "psi" not in panels and any(_series(rec, r, "psi") is not None for r in robots):
        notes.append(f"ψ not drawn: |ψ| < {PSI_MEANINGFUL_RAD:g} rad throughout (p_des lies along φ_des, so β = φ_des)")
    notes.append(_coincidence_note(panels, {"d": "d", "alpha": "α", "psi": "ψ", "lyapunov_V": "V"}))
    _footnote(fig, notes)
    fig.tight_layout()
    return fig


def velocities_figure(rec: Recording, info: RunInfo) -> Figure | None:
    """v and ω over sim time, one line per robot, ±v_max and ±ω_max (:func:`speed_limits`) dashed; None
    without either. A fleet's v panel is its per-robot speed panel."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    robots = plotted_robots(rec)
    colors = robot_colors(robots) if len(robots) > 1 else {"": "tab:blue"}
    v_max, omega_max = speed_limits()
    limits = {"v": (v_max, "m/s", "v [m/s]"), "omega": (omega_max, "rad/s", "ω [rad/s]")}
    panels: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    for leaf in limits:
        by_robot = {robot: series for robot in robots if (series := _series(rec, robot, leaf)) is not None}
        if by_robot:
            panels[leaf] = by_robot
    if not panels:
        return None
    fig = plt.figure(figsize=(8.0, 2.1 * len(panels) + 0.9))
    axes = _time_axes(fig, len(panels))
    _draw_panels(axes, panels, colors)
    for ax, (leaf, by_robot) in zip(axes, panels.items(), strict=True):
        limit, unit, label = limits[leaf]
        low = min(0.0, min(float(np.nanmin(v)) for _, v in by_robot.values()))
        both = leaf == "omega" or low < -0.5 * limit  # v: −v_max only for a run that reverses in earnest
        ax.axhline(
            limit, color="black", linestyle="--", linewidth=0.9, label=f"limit {'±' if both else ''}{limit:g} {unit}"
        )
        if both:
            ax.axhline(-limit, color="black", linestyle="--", linewidth=0.9)
        ax.set_ylabel(label)
        ax.set_ylim(-1.12 * limit if both else low - 0.06 * limit, 1.12 * limit)
    _goal_line(axes, info, robots)
    axes[0].set_title(info.title("commands (paper Fig. 11)"), loc="left")
    handles = [Line2D([], [], color=colors[r], label=_robot_label(r, info)) for r in robots if r]
    for ax in axes:
        _legend_right(ax, (handles if ax is axes[0] else []) + ax.get_legend_handles_labels()[0])
    notes = [
        "speed limits: the sim's (TurtleBot3 Waffle Pi, SimConfig); the recording does not carry them",
        _coincidence_note(panels, {"v": "v", "omega": "ω"}),
    ]
    _footnote(fig, notes)
    fig.tight_layout()
    return fig


class NothingToDrawError(ValueError):
    """A recording without a robot's positions or controller plots: no figure would show anything."""


def write_report(recording: Recording, out: Path, title: str | None = None, fallback: str | None = None) -> list[Path]:
    """Write the figures that have something to draw into ``out`` (created); return their paths in
    order (trajectory.png, errors.png, velocities.png; a figure without its data is left out).

    ``title``, ``fallback``: the scenario's name for the titles, over or under the recording's (:func:`run_info`).
    Raises :class:`NothingToDrawError` (and writes nothing) when no figure has data.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    info = run_info(recording, title, fallback)
    figures: list[tuple[str, Figure | None]] = []
    with plt.rc_context(_style()):
        figures.append(("trajectory.png", trajectory_figure(recording, info) if robot_names(recording) else None))
        figures.append(("errors.png", errors_figure(recording, info)))
        figures.append(("velocities.png", velocities_figure(recording, info)))
        drawn = [(file, fig) for file, fig in figures if fig is not None]
        if not drawn:
            raise NothingToDrawError(
                "nothing to draw: no robot positions (world/robot, world/robots/*) or controller plots"
            )
        out.mkdir(parents=True, exist_ok=True)
        written = []
        for file, fig in drawn:
            fig.savefig(out / file, dpi=DPI, bbox_inches="tight")
            plt.close(fig)
            written.append(out / file)
    return written


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", type=Path, help="a .rrd (run --record) or an .mcap bag (run --bag, record)")
    parser.add_argument("--out", type=Path, required=True, help="folder for the PNGs")
    parser.add_argument(
        "--title",
        default=None,
        help="the scenario's name in the titles (default: the one the recording carries, else the file name)",
    )


def _bag_scenario_name(path: Path) -> str | None:
    from apfnav.common.bag import read_bag
    from apfnav.common.scenario import ScenarioError, parse_world

    bag = read_bag(path)
    if not bag.scenario_toml:
        return None
    try:
        return parse_world(bag.scenario_toml, f"{path}:scenario.toml", "toml").name
    except ScenarioError:
        return None


def read_bag_as_recording(path: Path) -> Recording:
    """A bag through the Rerun bridge into a temporary .rrd, read back: the same figures as from a live run
    (and the scenario's name, which a bag carries in its scenario.toml)."""
    from apfnav.services.rerun_bridge.service import log_bag

    with tempfile.TemporaryDirectory(prefix="apfnav-report-") as tmp:
        rrd = Path(tmp) / "bag.rrd"
        log_bag(path, [rr.FileSink(str(rrd))])
        recording = read_recording(rrd)
    recording.scenario = _bag_scenario_name(path)
    return recording


def _read(path: Path) -> Recording:
    """A .rrd, or an .mcap bag; ValueError naming what is wrong with the file."""
    if path.suffix == ".mcap":
        from apfnav.common.bag import BagError  # ImportError names the bag extra

        try:
            return read_bag_as_recording(path)
        except BagError as exc:
            raise ValueError(str(exc)) from None
    try:
        return read_recording(path)
    except Exception as exc:  # rerun raises its own errors for files that are not recordings
        raise ValueError(f"{path}: not a readable Rerun recording ({exc})") from None


def _one_line(text: str) -> str:
    return " ".join(text.split())


def main(args: argparse.Namespace) -> int:
    """Write the figures; print each path on stdout, one per line. 2 with one line on stderr: no such file,
    an unreadable one, nothing to draw in it, or an ``--out`` it cannot write."""
    if not args.recording.is_file():
        print(f"apfnav report: {args.recording}: no such file", file=sys.stderr)
        return 2
    try:
        recording = _read(args.recording)
        written = write_report(recording, args.out, args.title, args.recording.stem)
    except (ImportError, ValueError) as exc:
        where = f"{args.recording}: " if isinstance(exc, NothingToDrawError) else ""
        print(f"apfnav report: {where}{_one_line(str(exc))}", file=sys.stderr)
        return 2
    except OSError as exc:  # --out is a file, or a folder it may not write
        print(f"apfnav report: cannot write {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    for path in written:
        print(path, flush=True)
    return 0
