"""Write the synthetic sample recordings and lanelet2 maps under ``data/sample/``.

The INTERACTION dataset is licence-gated, so the demo runs on two small scenes generated
here in the dataset's own formats:

* ``SAMPLE_Merge``: a main road with an on-ramp that joins it;
* ``SAMPLE_RoundaboutEntry``: a single-lane roundabout with four arms.

Every car is a kinematic bicycle (Rajamani, *Vehicle Dynamics and Control*, sec. 2.2;
the model of the paper's robot) referenced at its centre of mass::

    beta = atan(lr / (lf + lr) * tan(delta))
    x' = v cos(psi + beta),  y' = v sin(psi + beta),  psi' = v sin(beta) / lr,  v' = a

with lr = 1.738 m, lf = 1.058 m. The steering angle delta comes from pure pursuit of the
lane centreline (the rear axle aims at a point one look-ahead distance along the route),
the acceleration a from a speed law, the intelligent driver model (Treiber et al. 2000)
toward the car ahead and scripted yielding rules. Controls are held for each 0.1 s frame
and the state is integrated with RK4. The CSVs report the centre of mass: ``vx, vy`` its
velocity and ``psi_rad`` the body heading, which leads the velocity by the slip angle
beta (zero on straight roads, up to about 0.09 rad on the roundabout's circle).

The output is deterministic: a seeded numpy Generator draws the car sizes and speed
jitter, the simulation uses Python floats and ``math`` only, and every number is written
with fixed formatting (3 decimals in the CSVs, trailing zeros dropped like the real
files; 13 decimals of a degree in the maps). On one machine a rerun gives the same bytes.
Across machines the numbers agree to far below their printed precision, but not always
to the last printed digit:

* the maps' latitudes and longitudes are a cubic polynomial of the local metres whose
  coefficients are written below as exact decimal doubles (``--fit-projection`` refits
  them to pyproj's inverse UTM and prints them), so no PROJ version enters; the local
  metres themselves come from ``math.sin`` and ``math.cos`` on the lanes' arcs, whose last
  bit depends on the platform's libm, and 13 decimals of a degree (about 1e-8 m) can
  show it;
* every printed CSV value is checked to lie at least ``ROUNDING_MARGIN`` of its last
  decimal away from a rounding boundary, so that a platform whose ``math`` functions
  differ in the last bits (about 1e-13 m here) prints the same digits; the script stops
  with a message where a value comes closer.

The tests therefore compare a regenerated sample with the committed one number by number
with a tolerance and everything else exactly; ``--check`` compares byte for byte, a tool
for whoever regenerates the sample on the machine that wrote it.

Run ``python scripts/make_sample_data.py [--out data/sample]``, or ``--check`` to compare a
fresh run with ``--out``'s files byte for byte (exit 1 naming the first differing file).
"""

from __future__ import annotations

import argparse
import bisect
import math
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
HEADER = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"

DT = 0.1  # s, the dataset's frame period
LR = 1.738  # m, centre of mass to rear axle
LF = 1.058  # m, centre of mass to front axle
WHEELBASE = LR + LF
V_MAX = 12.0  # m/s
A_MIN, A_MAX = -4.0, 2.0  # m/s^2
JERK_DOWN, JERK_UP = 12.0, 5.0  # m/s^3, how fast the acceleration may fall / rise
STEER_MAX = 0.55  # rad
STEER_RATE = 0.4  # rad/s
STOP_SPEED = 0.05  # m/s: a braking car slower than this comes to rest in the frame
STOP_DECEL = 1.2  # m/s^2: a car starts braking for a stop line when it needs this much
IDM_ACCEL, IDM_DECEL, IDM_GAP = 1.5, 2.0, 2.0  # m/s^2, m/s^2, m
SPEED_GAIN = 0.6  # 1/s, free-road speed tracking
MERGE_GAP_GAIN, MERGE_SPEED_GAIN = 0.25, 0.6  # 1/s^2, 1/s: falling in behind at a merge

NODE_SPACING = 2.5  # m between map nodes along a border

# The dataset's maps are in UTM (zone 31, WGS84) minus the projected (0, 0). The inverse
# projection of the local square LONLAT_CENTRE_M +- LONLAT_HALF_WIDTH_M (both axes), as
# (i, j, lon_deg, lat_deg) coefficients of u^i v^j with u = (x - centre) / half width,
# v likewise; fitted to pyproj's inverse UTM, whose own forward projection of it lies within
# 1.7e-10 m of the local point (`--fit-projection` prints the fit and its error).
LONLAT_CENTRE_M, LONLAT_HALF_WIDTH_M = 1000.0, 250.0
LONLAT_POLYNOMIAL = (
    (0, 0, 0.008974348527057165, 0.009034905599133912),
    (0, 1, -1.8486206654868714e-08, 0.002258726399357063),
    (0, 2, -2.3107759280639515e-09, -1.5990203952598314e-13),
    (0, 3, -5.759825651210263e-17, -1.332688922413015e-14),
    (1, 0, 0.002243605654813949, 1.8610794176908708e-08),
    (1, 1, 1.3816310183608737e-11, 4.652698615385685e-09),
    (1, 2, 1.727073833337993e-12, 2.5839503005548732e-17),
    (2, 0, 2.310775998896577e-09, -6.9547108957207504e-12),
    (2, 1, 5.033408334056173e-17, -1.7386800726778222e-12),
    (3, 0, -5.756478735543343e-13, -2.429153006262997e-17),
)
# a printed value must lie this share of its last decimal away from a rounding boundary
ROUNDING_MARGIN = 1e-6


# ---------------------------------------------------------------------------- geometry


def wrap(angle: float) -> float:
    """The angle in [-pi, pi]."""
    return math.remainder(angle, 2.0 * math.pi)


def cos_sin(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin through libm, one value at a time, so that the bytes written do not
    depend on which SIMD kernels numpy picked on this machine."""
    return (
        np.array([math.cos(a) for a in angles]),
        np.array([math.sin(a) for a in angles]),
    )


def line(p0: Sequence[float], p1: Sequence[float]) -> Callable[[np.ndarray], np.ndarray]:
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    return lambda u: a + u[:, None] * (b - a)


def arc(centre: Sequence[float], radius: float, deg0: float, deg1: float):
    """A circular arc from angle deg0 to deg1 (counter-clockwise where deg1 > deg0)."""
    cx, cy = centre

    def point(u: np.ndarray) -> np.ndarray:
        c, s = cos_sin(np.radians(deg0 + u * (deg1 - deg0)))
        return np.stack([cx + radius * c, cy + radius * s], axis=1)

    return point


def bezier(p0, heading0_deg: float, p3, heading3_deg: float, k0: float, k3: float):
    """A cubic Bezier from p0 to p3 leaving p0 along heading0 and reaching p3 along
    heading3, with handle lengths k0, k3 (m)."""
    p0, p3 = np.asarray(p0, float), np.asarray(p3, float)
    h0, h3 = math.radians(heading0_deg), math.radians(heading3_deg)
    p1 = p0 + k0 * np.array([math.cos(h0), math.sin(h0)])
    p2 = p3 - k3 * np.array([math.cos(h3), math.sin(h3)])

    def point(u: np.ndarray) -> np.ndarray:
        w = 1.0 - u[:, None]
        v = u[:, None]
        return w**3 * p0 + 3.0 * w**2 * v * p1 + 3.0 * w * v**2 * p2 + v**3 * p3

    return point


def rotated(point: Callable, quarter_turns: int, centre: Sequence[float]):
    """The curve turned counter-clockwise by quarter_turns * 90 degrees about centre
    (exact: no trigonometry)."""
    cx, cy = centre

    def turned(u: np.ndarray) -> np.ndarray:
        p = point(u)
        dx, dy = p[:, 0] - cx, p[:, 1] - cy
        for _ in range(quarter_turns % 4):
            dx, dy = -dy, dx
        return np.stack([cx + dx, cy + dy], axis=1)

    return turned


def mirrored_reversed(point: Callable, x_axis: float):
    """The curve mirrored in the line x = x_axis and run backwards."""

    def mirror(u: np.ndarray) -> np.ndarray:
        p = point(1.0 - u)
        return np.stack([2.0 * x_axis - p[:, 0], p[:, 1]], axis=1)

    return mirror


class Curve:
    """A plane curve given on u in [0, 1], tabulated by arc length s (m)."""

    def __init__(self, point: Callable[[np.ndarray], np.ndarray], samples: int = 4001):
        self._point = point
        self._u = np.linspace(0.0, 1.0, samples)
        pts = point(self._u)
        seg = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
        self._s = np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def length(self) -> float:
        return float(self._s[-1])

    def points(self, s: np.ndarray) -> np.ndarray:
        """Points (n, 2) at arc lengths s (n,)."""
        return self._point(np.interp(np.asarray(s, float), self._s, self._u))

    def normals(self, s: np.ndarray) -> np.ndarray:
        """Unit left normals (n, 2) at arc lengths s (n,)."""
        u = np.interp(np.asarray(s, float), self._s, self._u)
        h = 1e-6
        d = self._point(np.minimum(u + h, 1.0)) - self._point(np.maximum(u - h, 0.0))
        d /= np.hypot(d[:, 0], d[:, 1])[:, None]
        return np.stack([-d[:, 1], d[:, 0]], axis=1)


@dataclass
class Piece:
    """One lanelet: the stretch [s0, s1] of a lane's centre curve."""

    name: str
    curve: Curve
    s0: float
    s1: float
    left_way: int = -1
    right_way: int = -1

    @property
    def length(self) -> float:
        return self.s1 - self.s0


# ---------------------------------------------------------------------------- the map


class MapBuilder:
    """Nodes, line strings and lanelets in local metres; writes lanelet2 OSM XML."""

    def __init__(self) -> None:
        self.nodes: list[tuple[float, float]] = []
        self.ways: list[tuple[list[int], str]] = []
        self.lanelets: list[Piece] = []

    def node(self, xy: Sequence[float]) -> int:
        self.nodes.append((float(xy[0]), float(xy[1])))
        return len(self.nodes) - 1

    def way(self, nodes: list[int], subtype: str) -> int:
        self.ways.append((nodes, subtype))
        return len(self.ways) - 1

    def strip(
        self,
        name: str,
        curve: Curve,
        cuts: Sequence[float],
        width: float,
        *,
        left: str | Sequence[str] = "solid",
        right: str | Sequence[str] = "solid",
        start: tuple[int, int] | None = None,
        end: tuple[int, int] | None = None,
        left_ways: Sequence[int] | None = None,
        nodes_per_piece: int | None = None,
    ) -> list[Piece]:
        """Lanelets along `curve` between consecutive arc lengths in `cuts`, `width` wide.

        start/end: existing (left, right) node ids for the first and last cross-section,
        so that the strip joins its neighbours. left_ways: existing ways to use as the
        left bounds (a border shared with the lane to the left). left/right: border
        subtype, one for all pieces or one per piece.
        """
        pieces = []
        half = 0.5 * width
        prev = start
        n_pieces = len(cuts) - 1
        for k in range(n_pieces):
            s0, s1 = cuts[k], cuts[k + 1]
            m = nodes_per_piece or max(1, math.ceil((s1 - s0) / NODE_SPACING - 1e-9))
            s = s0 + (s1 - s0) * np.arange(m + 1) / m
            centre, normal = curve.points(s), curve.normals(s)
            lefts, rights = centre + half * normal, centre - half * normal
            first = prev if prev is not None else (self.node(lefts[0]), self.node(rights[0]))
            lnodes = [] if left_ways is not None else [self.node(p) for p in lefts[1:-1]]
            rnodes = [self.node(p) for p in rights[1:-1]]
            if k == n_pieces - 1 and end is not None:
                last = end
            elif left_ways is not None:
                last = (self.ways[left_ways[k]][0][-1], self.node(rights[-1]))
            else:
                last = (self.node(lefts[-1]), self.node(rights[-1]))
            piece = Piece(f"{name}_{k}", curve, float(s0), float(s1))
            if left_ways is not None:
                piece.left_way = left_ways[k]
            else:
                sub = left if isinstance(left, str) else left[k]
                piece.left_way = self.way([first[0], *lnodes, last[0]], sub)
            sub = right if isinstance(right, str) else right[k]
            piece.right_way = self.way([first[1], *rnodes, last[1]], sub)
            self.lanelets.append(piece)
            pieces.append(piece)
            prev = last
        return pieces

    def end_nodes(self, piece: Piece) -> tuple[int, int]:
        return self.ways[piece.left_way][0][-1], self.ways[piece.right_way][0][-1]

    def border_node(self, way: int, xy: Sequence[float]) -> int:
        """The node of `way` nearest to xy."""
        nodes = self.ways[way][0]
        d = [math.hypot(self.nodes[n][0] - xy[0], self.nodes[n][1] - xy[1]) for n in nodes]
        return nodes[int(np.argmin(d))]

    def to_osm(self, reversed_ways: set[int]) -> str:
        """The map as lanelet2 OSM XML; the ways in reversed_ways are written backwards
        (as many real maps store some bounds against the lanelet's direction)."""
        out = ['<?xml version="1.0"?>', '<osm version="0.6" generator="lanelet2">']
        for i, (x, y) in enumerate(self.nodes):
            lon, lat = local_to_lonlat(float(x), float(y))
            out.append(
                f'  <node id="{1000 + i}" visible="true" version="1" '
                f'lat="{lat:.13f}" lon="{lon:.13f}" />'
            )
        for w, (nodes, subtype) in enumerate(self.ways):
            out.append(f'  <way id="{10000 + w}" visible="true" version="1">')
            order = nodes[::-1] if w in reversed_ways else nodes
            out.extend(f'    <nd ref="{1000 + n}" />' for n in order)
            out.append(f'    <tag k="subtype" v="{subtype}" />')
            out.append('    <tag k="type" v="line_thin" />')
            out.append("  </way>")
        for r, piece in enumerate(self.lanelets):
            out.append(f'  <relation id="{30000 + r}" visible="true" version="1">')
            out.append(f'    <member type="way" ref="{10000 + piece.left_way}" role="left" />')
            out.append(f'    <member type="way" ref="{10000 + piece.right_way}" role="right" />')
            for k, v in [("location", "urban"), ("one_way", "yes"), ("subtype", "road")]:
                out.append(f'    <tag k="{k}" v="{v}" />')
            out.append('    <tag k="type" v="lanelet" />')
            out.append("  </relation>")
        out.append("</osm>")
        return "\n".join(out) + "\n"


def some_reversed_ways(builder: MapBuilder) -> set[int]:
    """A fixed choice of bounds to store backwards: the right bound of every fourth
    lanelet from the second, the left bound of every fifth from the fourth (so a few
    lanelets have both reversed)."""
    ways = set()
    for i, piece in enumerate(builder.lanelets):
        if i % 4 == 1:
            ways.add(piece.right_way)
        if i % 5 == 3:
            ways.add(piece.left_way)
    return ways


# ---------------------------------------------------------------------------- routes


class Route:
    """A car's path: a chain of (piece, local s0, local s1) legs, densely sampled.

    Arc length s runs from 0 at the start of the first leg. The polyline goes on
    straight for a while past the end so that the steering look-ahead never runs out.
    """

    SPACING = 0.1  # m

    def __init__(self, legs: Sequence[tuple[Piece, float, float]]):
        self.legs = list(legs)
        self.leg_starts: list[float] = []
        chunks = []
        s = 0.0
        for k, (piece, a, b) in enumerate(self.legs):
            self.leg_starts.append(s)
            n = max(1, math.ceil((b - a) / self.SPACING))
            pts = piece.curve.points(piece.s0 + a + (b - a) * np.arange(n + 1) / n)
            chunks.append(pts if k == 0 else pts[1:])
            s += b - a
        self.length = s
        pts = np.concatenate(chunks)
        tail = pts[-1] - pts[-2]
        tail /= math.hypot(*tail)
        extra = pts[-1] + tail * (np.arange(1, 301) * self.SPACING)[:, None]
        xy = np.concatenate([pts, extra])
        seg = np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1]))
        keep = np.concatenate([[True], seg > 1e-9])  # legs meet at a shared point
        self.xy, seg = xy[keep], seg[keep[1:]]
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self._s_list = self.s.tolist()
        self._x = self.xy[:, 0].tolist()
        self._y = self.xy[:, 1].tolist()
        self._index = {piece.name: k for k, (piece, _, _) in enumerate(self.legs)}

    def point(self, s: float) -> tuple[float, float]:
        i = min(max(bisect.bisect_right(self._s_list, s) - 1, 0), len(self._s_list) - 2)
        t = (s - self._s_list[i]) / (self._s_list[i + 1] - self._s_list[i])
        return (
            self._x[i] + t * (self._x[i + 1] - self._x[i]),
            self._y[i] + t * (self._y[i + 1] - self._y[i]),
        )

    def heading(self, s: float) -> float:
        i = min(max(bisect.bisect_right(self._s_list, s) - 1, 0), len(self._s_list) - 2)
        return math.atan2(self._y[i + 1] - self._y[i], self._x[i + 1] - self._x[i])

    def project(self, x: float, y: float, s_guess: float) -> float:
        """Arc length of the point of the route nearest to (x, y), searched near s_guess."""
        i0 = bisect.bisect_right(self._s_list, s_guess) - 1
        lo, hi = max(i0 - 60, 0), min(i0 + 120, len(self._s_list) - 1)
        best, best_s = math.inf, s_guess
        for i in range(lo, hi):
            ax, ay = self._x[i], self._y[i]
            dx, dy = self._x[i + 1] - ax, self._y[i + 1] - ay
            seg2 = dx * dx + dy * dy
            t = min(max(((x - ax) * dx + (y - ay) * dy) / seg2, 0.0), 1.0)
            ex, ey = ax + t * dx - x, ay + t * dy - y
            d2 = ex * ex + ey * ey
            if d2 < best:
                best, best_s = d2, self._s_list[i] + t * math.sqrt(seg2)
        return best_s

    def start_of(self, piece_name: str) -> float:
        """Arc length at which the route enters the named piece."""
        return self.leg_starts[self._index[piece_name]]

    def locate(self, s: float) -> tuple[str, float]:
        """(piece name, arc length within the piece) at route arc length s."""
        k = min(max(bisect.bisect_right(self.leg_starts, s) - 1, 0), len(self.legs) - 1)
        piece, a, _ = self.legs[k]
        return piece.name, a + s - self.leg_starts[k]

    def coordinate(self, piece_name: str, local_s: float) -> float | None:
        """This route's arc length at a point given on a piece, or None off the route."""
        k = self._index.get(piece_name)
        if k is None:
            return None
        _, a, b = self.legs[k]
        if not a - 0.5 <= local_s <= b + 0.5:
            return None
        return self.leg_starts[k] + local_s - a


def whole(pieces: Sequence[Piece]) -> list[tuple[Piece, float, float]]:
    return [(p, 0.0, p.length) for p in pieces]


# ---------------------------------------------------------------------------- behaviour


@dataclass(frozen=True)
class GiveWay:
    """Treat `other`, projected onto my route through a merge point, as the car ahead
    while it is in front of me there: I slow down to fall in behind it. Active once my
    distance to the merge point is below my_range and the other's below other_range,
    while the other is moving (a car waiting at an entry is no reason to brake)."""

    other: str
    my_ref: float
    other_ref: float
    my_range: float
    other_range: float


@dataclass(frozen=True)
class StopFor:
    """Stop at my route's arc length stop_s while `other` is about to pass the merge
    point (closer than clear + its speed times t_gap, and not yet clear past it)."""

    other: str
    stop_s: float
    my_ref: float
    other_ref: float
    t_gap: float = 4.5
    clear: float = 3.0


@dataclass
class CarSpec:
    name: str
    route: Route
    spawn_frame: int
    speed: float  # m/s at spawn
    zones: Sequence[tuple[float, float]]  # (arc length from which, desired speed m/s)
    length: float
    width: float
    headway: float = 1.0  # s, the IDM time gap
    rules: list[GiveWay | StopFor] = field(default_factory=list)


@dataclass
class Car:
    spec: CarSpec
    track_id: int
    x: float
    y: float
    psi: float
    v: float
    s: float
    s_rear: float
    delta: float = 0.0
    accel: float = 0.0
    braking_for_stop: bool = False
    passed_stop: bool = False
    rows: list[tuple] = field(default_factory=list)

    @property
    def rear_axle(self) -> tuple[float, float]:
        return self.x - LR * math.cos(self.psi), self.y - LR * math.sin(self.psi)


def idm(v: float, v_lead: float, gap: float, v_des: float, headway: float) -> float:
    """Intelligent driver model acceleration (m/s^2) behind a leader `gap` m ahead."""
    s_star = IDM_GAP + max(
        0.0, v * headway + v * (v - v_lead) / (2 * math.sqrt(IDM_ACCEL * IDM_DECEL))
    )
    return IDM_ACCEL * (1.0 - (v / max(v_des, 0.1)) ** 4 - (s_star / max(gap, 0.1)) ** 2)


def desired_speed(spec: CarSpec, s: float, v: float) -> tuple[float, float]:
    """(desired speed here, the acceleration that slows down in time for the slowest
    zone ahead, or +inf)."""
    v_here = spec.zones[0][1]
    slow_down = math.inf
    for start, v_zone in spec.zones:
        if start <= s:
            v_here = v_zone
        elif v > v_zone and start - s < 60.0:
            a = (v_zone**2 - v**2) / (2.0 * max(start - s - 2.0, 1.0))
            slow_down = min(slow_down, a)
    return v_here, slow_down


def acceleration(car: Car, cars: dict[str, Car]) -> float:
    """The car's commanded acceleration given every car's current state."""
    spec = car.spec
    v_des, slow_down = desired_speed(spec, car.s, car.v)
    a = min(SPEED_GAIN * (v_des - car.v), A_MAX, slow_down)

    # the car ahead on the same lanes: the intelligent driver model
    for other in cars.values():
        if other is car:
            continue
        name, local = other.spec.route.locate(other.s)
        coord = spec.route.coordinate(name, local)
        if coord is not None and 0.0 < coord - car.s < 80.0:
            gap = coord - car.s - 0.5 * (spec.length + other.spec.length)
            a = min(a, idm(car.v, other.v, gap, v_des, spec.headway))
    # cars I give way to at a merge, projected onto my route through the merge point: a
    # softer linear law, as drivers open a gap over the whole approach
    for rule in spec.rules:
        other = cars.get(rule.other)
        if not isinstance(rule, GiveWay) or other is None:
            continue
        my_d, other_d = rule.my_ref - car.s, rule.other_ref - other.s
        coord = rule.my_ref - other_d
        near = my_d < rule.my_range and other_d < rule.other_range
        if near and other.v > 1.0 and 0.0 < coord - car.s < 80.0:
            gap = coord - car.s - 0.5 * (spec.length + other.spec.length)
            want = IDM_GAP + car.v * spec.headway
            a = min(a, MERGE_GAP_GAIN * (gap - want) + MERGE_SPEED_GAIN * (other.v - car.v))

    # stop lines
    blocked_at = None
    for rule in spec.rules:
        if isinstance(rule, StopFor) and not car.passed_stop:
            other = cars.get(rule.other)
            if other is None:
                continue
            other_d = rule.other_ref - other.s
            if -rule.clear < other_d < rule.clear + other.v * rule.t_gap:
                blocked_at = rule.stop_s
    if blocked_at is not None:
        gap = blocked_at - car.s
        need = car.v**2 / (2.0 * gap) if gap > 0.05 else math.inf
        if car.braking_for_stop or need > STOP_DECEL:
            if need > -A_MIN and not car.braking_for_stop and car.v > 1.0:
                car.passed_stop = True  # too late to stop: go
            else:
                car.braking_for_stop = True
                a = min(a, -need if car.v > 0.0 else 0.0)
    else:
        car.braking_for_stop = False
    return a


def steering(car: Car) -> float:
    """Pure pursuit: the rear axle follows the circle through the look-ahead point."""
    route = car.spec.route
    rx, ry = car.rear_axle
    car.s_rear = route.project(rx, ry, car.s_rear)
    look = min(max(2.0 + 0.5 * car.v, 3.0), 7.0)
    tx, ty = route.point(car.s_rear + look)
    alpha = wrap(math.atan2(ty - ry, tx - rx) - car.psi)
    dist = math.hypot(tx - rx, ty - ry)
    target = math.atan(2.0 * WHEELBASE * math.sin(alpha) / dist)
    step = STEER_RATE * DT
    delta = min(max(target, car.delta - step), car.delta + step)
    return min(max(delta, -STEER_MAX), STEER_MAX)


def slip(delta: float) -> float:
    return math.atan(LR / WHEELBASE * math.tan(delta))


def integrate(car: Car, a: float, delta: float) -> None:
    """Advance the car by one frame, controls held, with RK4."""
    beta = slip(delta)
    cb, sb = math.cos(beta), math.sin(beta)

    def deriv(psi: float, v: float) -> tuple[float, float, float]:
        c, s = math.cos(psi), math.sin(psi)
        return v * (c * cb - s * sb), v * (s * cb + c * sb), v * sb / LR

    x, y, psi, v = car.x, car.y, car.psi, car.v
    k1 = deriv(psi, v)
    k2 = deriv(psi + 0.5 * DT * k1[2], v + 0.5 * DT * a)
    k3 = deriv(psi + 0.5 * DT * k2[2], v + 0.5 * DT * a)
    k4 = deriv(psi + DT * k3[2], v + DT * a)
    car.x = x + DT / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
    car.y = y + DT / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    car.psi = wrap(psi + DT / 6.0 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2]))


def simulate(specs: Sequence[CarSpec], n_frames: int) -> list[Car]:
    """Run the scene for frames 1..n_frames; each car leaves when it reaches its route's
    end. Returns the cars with their rows, track ids in order of appearance."""
    order = sorted(range(len(specs)), key=lambda k: (specs[k].spawn_frame, k))
    ids = {specs[k].name: i + 1 for i, k in enumerate(order)}
    active: dict[str, Car] = {}
    finished: list[Car] = []
    for frame in range(1, n_frames + 1):
        for spec in specs:
            if spec.spawn_frame == frame:
                s = 0.5
                x, y = spec.route.point(s)
                psi = spec.route.heading(s)
                car = Car(spec, ids[spec.name], x, y, psi, spec.speed, s, s - LR)
                active[spec.name] = car
        controls = {}
        for name, car in active.items():
            delta = steering(car)
            a = acceleration(car, active)
            a = min(max(a, car.accel - JERK_DOWN * DT, A_MIN), car.accel + JERK_UP * DT, A_MAX)
            v_new = min(max(car.v + a * DT, 0.0), V_MAX)
            if v_new < STOP_SPEED and a < 0.0 and car.v <= -A_MIN * DT:
                v_new = 0.0  # come to rest within the frame, braking no harder than A_MIN
            controls[name] = (delta, v_new)
        for name, (delta, v_new) in controls.items():
            car = active[name]
            beta = slip(delta)
            vx = car.v * math.cos(car.psi + beta)
            vy = car.v * math.sin(car.psi + beta)
            car.rows.append((frame, car.x, car.y, vx, vy, car.psi, car.v, delta))
            a = (v_new - car.v) / DT
            integrate(car, a, delta)
            car.v, car.accel, car.delta = v_new, a, delta
            car.s = car.spec.route.project(car.x, car.y, car.s)
            for rule in car.spec.rules:
                if isinstance(rule, StopFor) and car.s > rule.stop_s + 0.5:
                    car.passed_stop = True
        for name in list(active):
            if active[name].s > active[name].spec.route.length - 0.5:
                finished.append(active.pop(name))
    finished.extend(active.values())
    return sorted(finished, key=lambda c: c.track_id)


# ---------------------------------------------------------------------------- output


def local_to_lonlat(x: float, y: float) -> tuple[float, float]:
    """(lon, lat) in degrees of the local point (x, y) m: LONLAT_POLYNOMIAL evaluated with
    ``+`` and ``*`` of Python floats in a fixed order (no ``**``, which calls libm's pow),
    so that every platform computes the same doubles."""
    u = (x - LONLAT_CENTRE_M) / LONLAT_HALF_WIDTH_M
    v = (y - LONLAT_CENTRE_M) / LONLAT_HALF_WIDTH_M
    if not (-1.0 <= u <= 1.0 and -1.0 <= v <= 1.0):
        raise SystemExit(f"map node ({x}, {y}) m is outside the fitted square of the projection")
    u_pow, v_pow = [1.0, u, u * u, u * u * u], [1.0, v, v * v, v * v * v]
    lon = lat = 0.0
    for i, j, c_lon, c_lat in LONLAT_POLYNOMIAL:
        lon += c_lon * (u_pow[i] * v_pow[j])
        lat += c_lat * (u_pow[i] * v_pow[j])
    return lon, lat


def fit_projection() -> str:
    """Refit LONLAT_POLYNOMIAL to pyproj's inverse UTM; returns its text and its error."""
    import pyproj

    utm = pyproj.Proj(proj="utm", zone=31, ellps="WGS84")
    x0, y0 = utm(0.0, 0.0)
    terms = [(i, j) for i in range(4) for j in range(4 - i)]
    grid = np.linspace(-1.0, 1.0, 81)
    u, v = (a.ravel() for a in np.meshgrid(grid, grid))
    c, h = LONLAT_CENTRE_M, LONLAT_HALF_WIDTH_M
    lon, lat = utm(c + h * u + x0, c + h * v + y0, inverse=True)
    design = np.stack([u**i * v**j for i, j in terms], axis=1)
    c_lon = np.linalg.lstsq(design, lon, rcond=None)[0]
    c_lat = np.linalg.lstsq(design, lat, rcond=None)[0]
    fit_lon, fit_lat = design @ c_lon, design @ c_lat
    back_x, back_y = utm(fit_lon, fit_lat)
    err = max(np.abs(back_x - x0 - (c + h * u)).max(), np.abs(back_y - y0 - (c + h * v)).max())
    rows = "".join(
        f"    ({i}, {j}, {float(a)!r}, {float(b)!r}),\n"
        for (i, j), a, b in zip(terms, c_lon, c_lat, strict=True)
    )
    return f"LONLAT_POLYNOMIAL = (\n{rows})\n# forward projection of the fit: within {err:.2g} m"


def fmt(value: float, decimals: int = 3) -> str:
    """Fixed-point with `decimals` decimals, trailing zeros dropped as in the real
    files ("1039", "4.6", "0"), never "-0". Stops where the value lies within
    ROUNDING_MARGIN of its last decimal from a rounding boundary (see the module's
    docstring): there, bits below the maths' precision would decide the digits."""
    scaled = abs(value) * 10**decimals
    if abs(scaled - math.floor(scaled) - 0.5) < ROUNDING_MARGIN and scaled > ROUNDING_MARGIN:
        raise SystemExit(f"{value!r} lies on a rounding boundary of {decimals} decimals")
    text = f"{value:.{decimals}f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def track_csv(cars: Sequence[Car]) -> str:
    lines = [HEADER]
    for car in cars:
        for frame, x, y, vx, vy, psi, _v, _delta in car.rows:
            lines.append(
                ",".join(
                    [
                        str(car.track_id),
                        str(frame),
                        str(100 * frame),
                        "car",
                        fmt(x),
                        fmt(y),
                        fmt(vx),
                        fmt(vy),
                        fmt(psi),
                        fmt(car.spec.length, 2),
                        fmt(car.spec.width, 2),
                    ]
                )
            )
    return "\n".join(lines) + "\n"


def car_size(rng: np.random.Generator) -> tuple[float, float]:
    length = round(float(rng.uniform(4.3, 4.9)), 2)
    width = round(float(rng.uniform(1.74, 1.86)), 2)
    return length, width


# ---------------------------------------------------------------------------- scenes


@dataclass
class Scene:
    name: str
    builder: MapBuilder
    specs: list[CarSpec]
    n_frames: int
    story: list[str]  # README lines, with {name} placeholders for track ids
    roles: dict[str, str]  # a few words per car for the README's table


def merge_scene() -> Scene:
    """A one-lane main road heading east along y = 1000 and an on-ramp from the south-west
    that runs beside it as an acceleration lane and then tapers into it."""
    rng = np.random.default_rng(20240601)
    lane = 3.6
    b = MapBuilder()
    main_curve = Curve(line((900.0, 1000.0), (1100.0, 1000.0)))
    main = b.strip(
        "main",
        main_curve,
        [0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0, 200.0],
        lane,
        right=["solid", "solid", "dashed", "dashed", "dashed", "solid", "solid"],
    )
    y_acc = 1000.0 - lane
    ramp_curve = Curve(
        lambda u: np.stack([900.0 + 60.0 * u, y_acc - 21.6 * (1.0 - u) ** 2], axis=1)
    )
    join = b.ways[main[2].right_way][0][0]  # main's right border at x = 960
    ramp = b.strip(
        "ramp",
        ramp_curve,
        [0.0, 0.5 * ramp_curve.length, ramp_curve.length],
        lane,
        end=(join, b.node((960.0, y_acc - 0.5 * lane))),
    )
    acc = b.strip(
        "accel",
        Curve(line((960.0, y_acc), (1020.0, y_acc))),
        [0.0, 30.0, 60.0],
        lane,
        start=b.end_nodes(ramp[-1]),
        left_ways=[main[2].right_way, main[3].right_way],
    )

    def taper_point(u: np.ndarray) -> np.ndarray:
        smooth = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
        return np.stack([1020.0 + 30.0 * u, y_acc + lane * smooth], axis=1)

    taper_curve = Curve(taper_point)
    taper = b.strip(
        "taper",
        taper_curve,
        [0.0, taper_curve.length],
        lane,
        left="dashed",
        start=b.end_nodes(acc[-1]),
        end=(b.ways[main[5].left_way][0][0], b.ways[main[5].right_way][0][0]),
    )
    main_route = Route(whole(main))
    ramp_route = Route(whole(ramp) + whole(acc) + whole(taper) + whole(main[5:]))
    m_ref = main_route.start_of("main_5")
    r_ref = ramp_route.start_of("main_5")
    ramp_zones = [(0.0, 10.0), (ramp_route.start_of("accel_0"), 11.0)]

    def car(name, route, frame, zones, rules=(), headway=1.0) -> CarSpec:
        length, width = car_size(rng)
        jitter = float(rng.uniform(-0.1, 0.1))
        zones = [(s, v + jitter) for s, v in zones]
        return CarSpec(name, route, frame, zones[0][1], zones, length, width, headway, list(rules))

    # Spawn frames are tuned by hand: R1 reaches the acceleration lane level with M1 and
    # gives way from there; R2 arrives a few metres ahead of M2, which only reacts once
    # R2 is in the last 35 m before the merge point.
    specs = [
        car("R1", ramp_route, 1, ramp_zones, [GiveWay("M1", r_ref, m_ref, 95.0, 150.0)]),
        car("M1", main_route, 3, [(0.0, 10.0)]),
        car("F1", main_route, 30, [(0.0, 10.0)], [GiveWay("R1", m_ref, r_ref, 90.0, 70.0)]),
        car("R2", ramp_route, 96, ramp_zones),
        car("M2", main_route, 101, [(0.0, 10.0)], [GiveWay("R2", m_ref, r_ref, 60.0, 35.0)]),
        car("F2", main_route, 118, [(0.0, 10.2)], headway=0.9),
    ]
    story = [
        "{M1} drives along the main road; {R1} comes up the ramp beside it, **yields**: "
        "slows down in the acceleration lane and merges behind {M1}.",
        "{F1} follows on the main road and lets {R1} in ahead of it.",
        "{R2} comes up the ramp slightly ahead of {M2} and **does not yield**: it merges "
        "in front, and {M2} has to brake.",
        "{F2} follows {M2} and brakes with it.",
    ]
    roles = {
        "R1": "on-ramp; yields to M1",
        "M1": "main road",
        "F1": "main road behind M1; lets R1 in",
        "R2": "on-ramp; merges ahead of M2 (does not yield)",
        "M2": "main road; brakes for R2",
        "F2": "main road behind M2",
    }
    return Scene("SAMPLE_Merge", b, specs, 400, story, roles)


def roundabout_scene() -> Scene:
    """A single-lane roundabout (centre (1000, 1000), lane centre radius 20 m, traffic
    counter-clockwise) with four arms; cars enter from the west and the south."""
    rng = np.random.default_rng(20240602)
    centre, radius, lane = (1000.0, 1000.0), 20.0, 4.0
    entry_deg, exit_deg = 305.0, 235.0  # where the south arm's lanes meet the circle
    b = MapBuilder()
    ring_curve = Curve(arc(centre, radius, entry_deg - 270.0, entry_deg + 90.0), 8001)
    quarter = 0.25 * ring_curve.length
    # the circle in quarters from the east arm's entry; traffic keeps the centre on its
    # left. Nodes every 5 degrees, so the exits leave from existing nodes.
    first = (
        b.node(ring_curve.points([0.0])[0] + (lane / 2) * ring_curve.normals([0.0])[0]),
        b.node(ring_curve.points([0.0])[0] - (lane / 2) * ring_curve.normals([0.0])[0]),
    )
    ring = b.strip(
        "ring",
        ring_curve,
        [k * quarter for k in range(5)],
        lane,
        right="dashed",
        start=first,
        end=first,
        nodes_per_piece=18,
    )
    # ring pieces: 0 = 35..125 deg, 1 = 125..215, 2 = 215..305, 3 = 305..395
    arm_x = 3.0
    approach = line((centre[0] + arm_x, 942.0), (centre[0] + arm_x, 966.0))
    c, s = math.cos(math.radians(entry_deg)), math.sin(math.radians(entry_deg))
    join = (centre[0] + radius * c, centre[1] + radius * s)
    entry = bezier((centre[0] + arm_x, 966.0), 90.0, join, entry_deg + 90.0, 7.0, 6.5)
    exit_ = mirrored_reversed(entry, centre[0])
    leave = line((centre[0] - arm_x, 966.0), (centre[0] - arm_x, 942.0))
    arms = {}
    for k, arm in enumerate(["S", "E", "N", "W"]):
        a_curve = Curve(rotated(approach, k, centre))
        e_curve = Curve(rotated(entry, k, centre))
        x_curve = Curve(rotated(exit_, k, centre))
        l_curve = Curve(rotated(leave, k, centre))
        ring_in = ring[(3 + k) % 4]  # the quarter that starts at this arm's entry
        ring_out = ring[(2 + k) % 4]  # the quarter this arm's exit leaves from
        inner = b.ways[ring_in.left_way][0][0]
        outer = b.ways[ring_in.right_way][0][0]
        app = b.strip(f"{arm}_in", a_curve, [0.0, 0.5 * a_curve.length, a_curve.length], lane)
        ent = b.strip(
            f"{arm}_entry",
            e_curve,
            [0.0, e_curve.length],
            lane,
            right="dashed",
            start=b.end_nodes(app[-1]),
            end=(inner, outer),
        )
        p0 = x_curve.points([0.0])[0]
        n0 = x_curve.normals([0.0])[0]
        ext = b.strip(
            f"{arm}_exit",
            x_curve,
            [0.0, x_curve.length],
            lane,
            left="dashed",
            start=(
                b.border_node(ring_out.left_way, p0 + 0.5 * lane * n0),
                b.border_node(ring_out.right_way, p0 - 0.5 * lane * n0),
            ),
        )
        out = b.strip(
            f"{arm}_out",
            l_curve,
            [0.0, 0.5 * l_curve.length, l_curve.length],
            lane,
            start=b.end_nodes(ext[-1]),
        )
        arms[arm] = (app, ent, ext, out, ring_in, ring_out)

    # the next arm's exit leaves 20 degrees after this arm's entry
    exit_into_quarter = radius * math.radians(exit_deg + 90.0 - entry_deg)

    def path(src: str, dst: str) -> Route:
        app, ent, _, _, ring_in, _ = arms[src]
        _, _, ext, out, _, ring_out = arms[dst]
        legs = whole(app) + whole(ent)
        k = ring.index(ring_in)
        while ring[k] is not ring_out:
            legs.append((ring[k], 0.0, ring[k].length))
            k = (k + 1) % 4
        legs.append((ring_out, 0.0, exit_into_quarter))
        return Route(legs + whole(ext) + whole(out))

    west_east = path("W", "E")
    south_north = path("S", "N")
    c_ref = west_east.start_of("ring_3")
    e_ref = south_north.start_of("ring_3")
    # where the entering car's centre line crosses the circle's outer border
    s_grid = np.arange(0.0, e_ref, 0.05)
    pts = np.array([south_north.point(float(si)) for si in s_grid])
    outside = np.hypot(pts[:, 0] - centre[0], pts[:, 1] - centre[1]) > radius + 0.5 * lane
    s_border = float(s_grid[np.nonzero(outside)[0][-1]])

    def zones(route: Route) -> list[tuple[float, float]]:
        entry_start = route.leg_starts[2]  # legs: approach (2), entry, circle..., exit, out (2)
        exit_start = route.leg_starts[-3]
        return [
            (0.0, 7.5),
            (entry_start - 4.0, 5.5),
            (route.leg_starts[3], 6.5),
            (exit_start + 8.0, 8.5),
        ]

    def car(name, route, frame, stops_for=(), gives_way=()) -> CarSpec:
        """A car that stops at the circle's edge (its front 1.5 m short of it) while a
        car in stops_for is about to pass, and falls in behind those in gives_way."""
        length, width = car_size(rng)
        jitter = float(rng.uniform(-0.2, 0.2))
        zs = [(s, v + jitter) for s, v in zones(route)]
        my_ref, other_ref = (e_ref, c_ref) if route is south_north else (c_ref, e_ref)
        stop_s = s_border - 0.5 * length - 1.5
        rules: list[GiveWay | StopFor] = [StopFor(o, stop_s, my_ref, other_ref) for o in stops_for]
        rules += [GiveWay(o, my_ref, other_ref, 30.0, r) for o, r in gives_way]
        return CarSpec(name, route, frame, zs[0][1], zs, length, width, rules=rules)

    # Spawn frames are tuned by hand: E1 reaches the entry just before C1 and waits for
    # C1 and C2; E2 comes once E1 has gone, a few metres ahead of C3 at the merge point.
    # The circulating cars drive 31 m more than the entering ones to the merge point.
    specs = [
        car("C1", west_east, 1),
        car("C2", west_east, 22),
        car("E1", south_north, 45, stops_for=["C1", "C2"], gives_way=[("C1", 40), ("C2", 40)]),
        car("C3", west_east, 116, gives_way=[("E2", 12.0)]),
        car("E2", south_north, 160),
    ]
    story = [
        "{C1} and {C2} enter from the west and circulate counter-clockwise past the south "
        "entry to the east exit.",
        "{E1} arrives at the south entry, **yields**: stops at the circle's edge (speed "
        "exactly 0) until {C1} and {C2} have passed, then enters behind them toward the "
        "north exit.",
        "{E2} enters from the south just ahead of the circulating {C3} and **does not "
        "yield**: {C3} brakes behind it.",
    ]
    roles = {
        "C1": "west to east, circulating",
        "C2": "west to east, circulating",
        "E1": "south to north; yields: stops for C1 and C2",
        "C3": "west to east, circulating; brakes for E2",
        "E2": "south to north; enters ahead of C3 (does not yield)",
    }
    return Scene("SAMPLE_RoundaboutEntry", b, specs, 400, story, roles)


# ---------------------------------------------------------------------------- driver


def readme(scenes: Sequence[tuple[Scene, list[Car]]]) -> str:
    lines = [
        "# Sample recordings (synthetic)",
        "",
        "Two small scenes in the INTERACTION dataset's formats, so that the demo runs "
        "without the licence-gated dataset. They are **synthetic**: generated by "
        "`scripts/make_sample_data.py`, not recorded. Regenerate them (byte for byte the "
        "same) with",
        "",
        "```",
        "python scripts/make_sample_data.py --out data/sample",
        "```",
        "",
        "and `tests/test_sample_data.py` checks that the files here match the script.",
        "",
        "- `recorded_trackfiles/<scene>/vehicle_tracks_000.csv`: "
        "`track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width`, "
        "10 Hz, `timestamp_ms = 100 * frame_id`, sorted by (track_id, frame_id), metres "
        "in a local frame around (1000, 1000), m/s, radians.",
        "- `maps/<scene>.osm`: lanelet2 maps of the same roads (lat/lon inverse of UTM "
        "zone 31 minus the projected (0, 0), as in the dataset). Some lanelets store a "
        "bound against the lanelet's direction, as real maps do; readers re-orient them.",
        "",
        "Each car is a kinematic bicycle (lr = 1.738 m, lf = 1.058 m) steered by pure "
        "pursuit of its lane centre line, with a speed law, the intelligent driver model "
        "toward the car ahead and scripted yielding; speeds stay in [0, 12] m/s and "
        "accelerations in [-4, 2] m/s^2. `x, y` are the centre of mass, `vx, vy` its "
        "velocity and `psi_rad` the body heading, which differs from the direction of "
        "the velocity by the slip angle (zero on straight roads, up to about 0.09 rad on "
        "the roundabout). At a stop `vx = vy = 0` exactly and `psi_rad` holds.",
        "",
    ]
    for scene, cars in scenes:
        ids = {car.spec.name: f"car {car.track_id}" for car in cars}
        frames = [row[0] for car in cars for row in car.rows]
        lines.append(f"## {scene.name}")
        lines.append("")
        lines.append(
            f"{len(cars)} cars, frames {min(frames)}-{max(frames)} "
            f"({(max(frames) - min(frames)) / 10:.1f} s)."
        )
        lines.append("")
        lines.extend(f"- {line.format(**ids)}" for line in scene.story)
        lines.append("")
        lines.append("| track_id | role | frames | speed (m/s) | at rest |")
        lines.append("| --- | --- | --- | --- | --- |")
        for car in cars:
            speeds = [row[6] for row in car.rows]
            rest = sum(1 for v in speeds if v == 0.0) / 10
            role = scene.roles[car.spec.name]
            for name, label in ids.items():
                role = role.replace(name, label)
            lines.append(
                f"| {car.track_id} | {role} | {car.rows[0][0]}-{car.rows[-1][0]} | "
                f"{min(speeds):.1f}-{max(speeds):.1f} | {rest:.1f} s |"
            )
        lines.append("")
    return "\n".join(lines)


def build(out: Path) -> None:
    """Write every sample file under `out`."""
    done = []
    for scene in [merge_scene(), roundabout_scene()]:
        cars = simulate(scene.specs, scene.n_frames)
        csv_path = out / "recorded_trackfiles" / scene.name / "vehicle_tracks_000.csv"
        osm_path = out / "maps" / f"{scene.name}.osm"
        csv_path.parent.mkdir(parents=True, exist_ok=True)
        osm_path.parent.mkdir(parents=True, exist_ok=True)
        csv_path.write_text(track_csv(cars), newline="\n")
        osm_path.write_text(scene.builder.to_osm(some_reversed_ways(scene.builder)), newline="\n")
        done.append((scene, cars))
    (out / "README.md").write_text(readme(done), newline="\n")


def check(committed: Path) -> int:
    """Regenerate the sample into a temporary folder and compare it with `committed` byte
    for byte. Returns 0 when every file matches, else 1 after naming the first mismatch."""
    with tempfile.TemporaryDirectory() as tmp:
        fresh = Path(tmp)
        build(fresh)
        names = sorted(str(p.relative_to(fresh)) for p in fresh.rglob("*") if p.is_file())
        for name in names:
            new, old = (fresh / name).read_bytes(), (committed / name)
            if not old.is_file():
                print(f"{old}: missing (a fresh run writes it)")
                return 1
            if new != old.read_bytes():
                at = len(os.path.commonprefix([new, old.read_bytes()]))
                print(f"{old}: differs from a fresh run at byte {at}")
                return 1
    print(f"{committed}: {len(names)} files, byte-identical to a fresh run")
    return 0


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "data" / "sample")
    parser.add_argument(
        "--fit-projection",
        action="store_true",
        help="Print LONLAT_POLYNOMIAL refitted to pyproj's inverse UTM, and exit.",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="Regenerate into a temporary folder and compare with --out byte for byte; exit 1 "
        "naming the first file that differs (the platform's libm may move a map's last digit).",
    )
    args = parser.parse_args(argv)
    if args.fit_projection:
        print(fit_projection())
        return
    if args.check:
        raise SystemExit(check(args.out))
    build(args.out)
    print(f"wrote sample data under {args.out}")


if __name__ == "__main__":
    main()
