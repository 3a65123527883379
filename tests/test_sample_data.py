"""The synthetic sample data in data/sample: the script regenerates it (to the last printed
digit, on any platform), the recordings keep the INTERACTION format's invariants and a
kinematic bicycle's kinematics, each scene holds close interactions, and the cars drive on the map's lanelets.

Everything here reads the committed files with pandas, xml.etree and pyproj only, not
with the package's own readers, so that it checks the data rather than the readers."""

from __future__ import annotations

import importlib.util
import math
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from decimal import Decimal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from pyproj import Proj

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"
SCRIPT = REPO / "scripts" / "make_sample_data.py"
SCENES = ["SAMPLE_Merge", "SAMPLE_RoundaboutEntry"]
HEADER = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"
LR = 1.738  # m, the bicycle model's centre of mass to rear axle
DT = 0.1  # s
MOVING = 1.0  # m/s


def csv_path(scene: str) -> Path:
    return SAMPLE / "recorded_trackfiles" / scene / "vehicle_tracks_000.csv"


def osm_path(scene: str) -> Path:
    return SAMPLE / "maps" / f"{scene}.osm"


def tracks(scene: str) -> pd.DataFrame:
    frame = pd.read_csv(csv_path(scene))
    frame["speed"] = np.hypot(frame.vx, frame.vy)
    return frame


def wrap(angles: np.ndarray) -> np.ndarray:
    return (angles + np.pi) % (2.0 * np.pi) - np.pi


def per_track(frame: pd.DataFrame):
    for track_id, track in frame.groupby("track_id", sort=True):
        yield track_id, track.reset_index(drop=True)


def box_runs(inside: np.ndarray, frames: np.ndarray) -> list[slice]:
    """Maximal runs of consecutive frames where `inside` holds."""
    runs, start = [], None
    for k in range(len(inside) + 1):
        ok = k < len(inside) and inside[k] and (start is None or frames[k] == frames[k - 1] + 1)
        if ok and start is None:
            start = k
        elif not ok and start is not None:
            runs.append(slice(start, k))
            start = k if k < len(inside) and inside[k] else None
    return runs


def close_pairs(frame: pd.DataFrame, box: float = 20.0, near: float = 10.0, seconds: float = 4.0):
    """Ordered (robot, human) pairs where the human stays within |px|, |py| <= box of the
    robot, in the robot's heading frame, for at least `seconds`, and comes within `near`
    metres (centre to centre) during that time. Returns {(robot, human): closest m}."""
    cars = dict(per_track(frame))
    pairs = {}
    for robot_id, robot in cars.items():
        for human_id, human in cars.items():
            if robot_id == human_id:
                continue
            both = robot.merge(human, on="frame_id", suffixes=("_r", "_h"))
            if both.empty:
                continue
            dx, dy = both.x_h - both.x_r, both.y_h - both.y_r
            c, s = np.cos(both.psi_rad_r), np.sin(both.psi_rad_r)
            px, py = c * dx + s * dy, -s * dx + c * dy
            inside = ((px.abs() <= box) & (py.abs() <= box)).to_numpy()
            dist = np.hypot(dx, dy).to_numpy()
            for run in box_runs(inside, both.frame_id.to_numpy()):
                if (run.stop - run.start - 1) * DT >= seconds and dist[run].min() <= near:
                    closest = float(dist[run].min())
                    pairs[(robot_id, human_id)] = min(closest, pairs.get((robot_id, human_id), 1e9))
    return pairs


# ---------------------------------------------------------------------------- the map


PROJ = Proj(proj="utm", zone=31, ellps="WGS84")
ORIGIN = PROJ(0.0, 0.0)


def read_map(scene: str):
    """(root element, {node id: (x, y)} in local metres, {way id: (n, 2) array},
    [(relation id, left (n, 2), right (m, 2))] as stored)."""
    root = ET.parse(osm_path(scene)).getroot()
    nodes = root.findall("node")
    ids = [int(n.get("id")) for n in nodes]
    lat = np.array([float(n.get("lat")) for n in nodes])
    lon = np.array([float(n.get("lon")) for n in nodes])
    x, y = PROJ(lon, lat)
    xy = {i: (xi - ORIGIN[0], yi - ORIGIN[1]) for i, xi, yi in zip(ids, x, y, strict=True)}
    ways = {
        int(w.get("id")): np.array([xy[int(nd.get("ref"))] for nd in w.findall("nd")])
        for w in root.findall("way")
    }
    lanelets = []
    for rel in root.findall("relation"):
        tags = {t.get("k"): t.get("v") for t in rel.findall("tag")}
        if tags.get("type") != "lanelet":
            continue
        roles = {m.get("role"): int(m.get("ref")) for m in rel.findall("member")}
        lanelets.append((int(rel.get("id")), ways[roles["left"]], ways[roles["right"]]))
    return root, xy, ways, lanelets


def same_way_round(left: np.ndarray, right: np.ndarray) -> bool:
    """Whether two bounds run the same way: their ends pair up more closely so."""
    straight = np.hypot(*(left[0] - right[0])) + np.hypot(*(left[-1] - right[-1]))
    crossed = np.hypot(*(left[0] - right[-1])) + np.hypot(*(left[-1] - right[0]))
    return bool(straight <= crossed)


def polygon(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The lanelet's outline: the left bound, then the right bound run back."""
    if not same_way_round(left, right):
        right = right[::-1]
    return np.concatenate([left, right[::-1]])


def inside_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule for points (n, 2) against a closed polygon (m, 2)."""
    x, y = points[:, :1], points[:, 1:]
    x1, y1 = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    crosses = (y1 > y) != (y2 > y)
    dy = np.where(y2 == y1, 1.0, y2 - y1)
    x_cross = x1 + (y - y1) * (x2 - x1) / dy
    return ((crosses & (x < x_cross)).sum(axis=1) % 2) == 1


def length(polyline: np.ndarray) -> float:
    return float(np.hypot(*np.diff(polyline, axis=0).T).sum())


# ---------------------------------------------------------------------------- tests


# a number as printed: sign, digits, an optional fraction, an optional exponent
NUMBER = re.compile(r"[-+]?\d+(?:\.(\d+))?(?:[eE][-+]?\d+)?")


def printed_differences(fresh: str, committed: str, limit: int = 5) -> list[str]:
    """Where two printed texts differ beyond the platform's last bit: the text between the
    numbers must match exactly, an integer exactly, and a decimal number within one unit of
    its last printed decimal (libm's last bit can move the last digit of a rounded print,
    never two). Returns up to `limit` descriptions, empty when the texts agree."""
    a_numbers, b_numbers = list(NUMBER.finditer(fresh)), list(NUMBER.finditer(committed))
    a_text, b_text = NUMBER.sub("#", fresh), NUMBER.sub("#", committed)
    if a_text != b_text:
        at = len(os.path.commonprefix([a_text, b_text]))
        return [f"the text between the numbers differs near {b_text[max(0, at - 30) : at + 30]!r}"]
    found = []
    for a, b in zip(a_numbers, b_numbers, strict=True):
        if a.group(1) is None and b.group(1) is None:
            close = a.group(0) == b.group(0)
        else:
            decimals = max(len(a.group(1) or ""), len(b.group(1) or ""))
            # exact decimal arithmetic: a float difference would blur the one-unit bound
            close = abs(Decimal(a.group(0)) - Decimal(b.group(0))) <= Decimal(1).scaleb(-decimals)
        if not close:
            line = committed.count("\n", 0, b.start()) + 1
            found.append(f"line {line}: {a.group(0)} (fresh) against {b.group(0)} (committed)")
            if len(found) >= limit:
                break
    return found


def test_the_printed_comparison_tolerates_the_last_digit_and_nothing_more() -> None:
    line = '<node id="1000" lat="0.0090511609704" lon="0.0080769065016" />'
    assert printed_differences(line, line.replace("09704", "09705")) == []
    assert printed_differences(line, line.replace("09704", "09706"))
    assert printed_differences(line, line.replace('id="1000"', 'id="1001"'))
    assert printed_differences(line, line.replace("lon=", "lan="))
    assert printed_differences("1,2,8.163\n", "1,2,8.164\n") == []
    assert printed_differences("1,2,8.163\n", "1,2,8.165\n")
    assert printed_differences("a 1 b", "a 1 b 2")


def test_regenerating_the_sample_gives_the_committed_data(tmp_path: Path) -> None:
    # pyproj is blocked: the maps' lat/lon come from the script's own polynomial. Numbers
    # are compared to the last printed digit, not byte for byte: the local metres come from
    # math.sin/cos, whose last bit differs between libms and CPUs (`make_sample_data.py
    # --check` compares bytes, for whoever regenerates the sample)
    block_pyproj = (
        "import runpy, sys; sys.modules['pyproj'] = None; "
        f"sys.argv = [{str(SCRIPT)!r}, '--out', {str(tmp_path)!r}]; "
        f"runpy.run_path({str(SCRIPT)!r}, run_name='__main__')"
    )
    subprocess.run([sys.executable, "-c", block_pyproj], check=True)
    written = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    assert [str(p) for p in written] == sorted(
        [
            "README.md",
            *(f"maps/{s}.osm" for s in SCENES),
            *(f"recorded_trackfiles/{s}/vehicle_tracks_000.csv" for s in SCENES),
        ]
    )
    for rel in written:
        committed = SAMPLE / rel
        assert committed.exists(), f"{rel} is not in data/sample"
        differences = printed_differences((tmp_path / rel).read_text(), committed.read_text())
        assert not differences, f"{rel} differs from a fresh run of {SCRIPT.name}: {differences}"


@pytest.mark.parametrize("scene", SCENES)
def test_recordings_keep_the_interaction_invariants(scene: str) -> None:
    path = csv_path(scene)
    assert path.read_text().splitlines()[0] == HEADER
    assert path.stat().st_size < 150_000
    frame = pd.read_csv(path)
    assert not frame.isna().any().any()
    for column in ["track_id", "frame_id", "timestamp_ms"]:
        assert pd.api.types.is_integer_dtype(frame[column]), column
    assert (frame.agent_type == "car").all()
    keys = list(zip(frame.track_id, frame.frame_id, strict=True))
    assert keys == sorted(keys) and len(set(keys)) == len(keys)
    assert (frame.timestamp_ms == 100 * frame.frame_id).all()
    assert frame.frame_id.min() == 1
    ids = sorted(frame.track_id.unique())
    assert ids == list(range(1, len(ids) + 1)) and 5 <= len(ids) <= 8
    for _, track in per_track(frame):
        assert (np.diff(track.frame_id) == 1).all(), "a gap inside a track"
        assert track.length.nunique() == 1 and track.width.nunique() == 1
    assert frame.length.between(4.3, 4.9).all() and frame.width.between(1.7, 1.9).all()
    assert frame.x.between(850, 1150).all() and frame.y.between(850, 1150).all()
    assert 20.0 <= (frame.frame_id.max() - frame.frame_id.min()) * DT <= 40.0


@pytest.mark.parametrize("scene", SCENES)
def test_velocities_match_the_central_differences_of_positions(scene: str) -> None:
    errors = []
    for _, track in per_track(tracks(scene)):
        cx = (track.x.to_numpy()[2:] - track.x.to_numpy()[:-2]) / (2 * DT)
        cy = (track.y.to_numpy()[2:] - track.y.to_numpy()[:-2]) / (2 * DT)
        errors.append(np.hypot(cx - track.vx.to_numpy()[1:-1], cy - track.vy.to_numpy()[1:-1]))
    errors = np.concatenate(errors)
    assert np.median(errors) < 0.1
    assert np.quantile(errors, 0.99) < 0.3


@pytest.mark.parametrize("scene", SCENES)
def test_heading_follows_the_velocity_up_to_the_bicycle_slip_angle(scene: str) -> None:
    # psi_rad is the body heading of a kinematic bicycle referenced at its centre of
    # mass: the velocity points along psi + beta, with psi' = v sin(beta) / lr.
    gaps, slip_errors = [], []
    for _, track in per_track(tracks(scene)):
        psi, v = track.psi_rad.to_numpy(), track.speed.to_numpy()
        gap = wrap(np.arctan2(track.vy, track.vx).to_numpy() - psi)
        moving = v > MOVING
        gaps.append(gap[moving])
        yaw_rate = wrap(psi[2:] - psi[:-2]) / (2 * DT)
        inner = moving[1:-1]
        beta = np.arcsin(np.clip(LR * yaw_rate[inner] / v[1:-1][inner], -1, 1))
        slip_errors.append(np.abs(gap[1:-1][inner] - beta))
    gaps, slip_errors = np.concatenate(gaps), np.concatenate(slip_errors)
    assert np.abs(gaps).max() < 0.1
    assert np.median(np.abs(gaps)) < 0.08
    assert np.median(slip_errors) < 0.005 and slip_errors.max() < 0.03


@pytest.mark.parametrize("scene", SCENES)
def test_cars_at_rest_have_zero_velocity_and_hold_position_and_heading(scene: str) -> None:
    longest_rest = 0.0
    for _, track in per_track(tracks(scene)):
        rest = (track.vx == 0) & (track.vy == 0)
        assert ((track.speed == 0) == rest).all()
        held = rest & rest.shift(1, fill_value=False)
        for column in ["x", "y", "psi_rad"]:
            assert (track[column].diff()[held] == 0).all(), column
        for run in box_runs(rest.to_numpy(), track.frame_id.to_numpy()):
            longest_rest = max(longest_rest, (run.stop - run.start) * DT)
    if scene == "SAMPLE_RoundaboutEntry":
        assert longest_rest >= 3.0, "the yielding car should wait a few seconds"


@pytest.mark.parametrize("scene", SCENES)
def test_speeds_and_accelerations_stay_within_the_model_bounds(scene: str) -> None:
    frame = tracks(scene)
    assert frame.speed.max() <= 12.0 + 1e-3
    for _, track in per_track(frame):
        accel = np.diff(track.speed) / DT
        # 3-decimal rounding of vx, vy moves the speed by about 1e-3 m/s
        assert accel.min() >= -4.0 - 0.03 and accel.max() <= 2.0 + 0.03


@pytest.mark.parametrize("scene", SCENES)
def test_each_scene_has_at_least_three_close_ordered_pairs(scene: str) -> None:
    pairs = close_pairs(tracks(scene))
    assert len(pairs) >= 3, pairs


def corners(row, suffix: str) -> np.ndarray:
    c, s = math.cos(row["psi_rad" + suffix]), math.sin(row["psi_rad" + suffix])
    half_l, half_w = 0.5 * row["length" + suffix], 0.5 * row["width" + suffix]
    local = [(half_l, half_w), (-half_l, half_w), (-half_l, -half_w), (half_l, -half_w)]
    return np.array(
        [[row["x" + suffix] + c * a - s * b, row["y" + suffix] + s * a + c * b] for a, b in local]
    )


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quadrilaterals."""
    for poly in (a, b):
        for k in range(4):
            edge = poly[(k + 1) % 4] - poly[k]
            normal = np.array([-edge[1], edge[0]])
            pa, pb = a @ normal, b @ normal
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


@pytest.mark.parametrize("scene", SCENES)
def test_no_two_cars_ever_overlap(scene: str) -> None:
    frame = tracks(scene)
    both = frame.merge(frame, on="frame_id", suffixes=("_a", "_b"))
    both = both[both.track_id_a < both.track_id_b]
    both = both[np.hypot(both.x_a - both.x_b, both.y_a - both.y_b) < 6.0]
    assert not both.empty  # they do come close
    for _, row in both.iterrows():
        assert not boxes_overlap(corners(row, "_a"), corners(row, "_b")), (
            f"cars {row.track_id_a} and {row.track_id_b} overlap at frame {row.frame_id}"
        )


@pytest.mark.parametrize("scene", SCENES)
def test_moving_points_lie_inside_the_map_lanelets(scene: str) -> None:
    _, _, _, lanelets = read_map(scene)
    frame = tracks(scene)
    points = frame.loc[frame.speed > MOVING, ["x", "y"]].to_numpy()
    covered = np.zeros(len(points), bool)
    for _, left, right in lanelets:
        covered |= inside_polygon(points, polygon(left, right))
    assert covered.mean() >= 0.95, f"{covered.mean():.1%} of moving points on a lanelet"


@pytest.mark.parametrize("scene", SCENES)
def test_maps_are_lanelet2_osm_with_some_bounds_stored_backwards(scene: str) -> None:
    root, xy, ways, lanelets = read_map(scene)
    assert root.tag == "osm" and root.get("version") == "0.6"
    assert root.get("generator") == "lanelet2"
    for node in root.findall("node"):
        for key in ["lat", "lon"]:
            digits = node.get(key).lstrip("-").replace(".", "").lstrip("0")
            assert len(digits) >= 11, node.get(key)
    used = {int(nd.get("ref")) for nd in root.iter("nd")}
    assert used == set(xy), "every node is on a way"
    for way in root.findall("way"):
        tags = {t.get("k"): t.get("v") for t in way.findall("tag")}
        assert tags["type"] == "line_thin" and tags["subtype"] in {"solid", "dashed"}
    for rel in root.findall("relation"):
        tags = {t.get("k"): t.get("v") for t in rel.findall("tag")}
        assert tags == {"type": "lanelet", "subtype": "road", "location": "urban", "one_way": "yes"}
        roles = sorted(m.get("role") for m in rel.findall("member"))
        assert roles == ["left", "right"]
        assert all(m.get("type") == "way" for m in rel.findall("member"))
    backwards = 0
    for _, left, right in lanelets:
        assert 10.0 <= 0.5 * (length(left) + length(right)) <= 40.0
        relative = not same_way_round(left, right)
        if relative:
            right = right[::-1]
        # with both bounds running the same way, the left one must lie on their left
        direction = (left[-1] - left[0]) + (right[-1] - right[0])
        offset = left.mean(axis=0) - right.mean(axis=0)
        against = direction[0] * offset[1] - direction[1] * offset[0] < 0
        backwards += relative or against
    assert 0 < backwards < len(lanelets)


def test_the_merge_has_one_car_that_yields_and_one_that_does_not() -> None:
    # ids as in data/sample/README.md: 1 yields to 2; 4 cuts in ahead of 5, which brakes
    frame = tracks("SAMPLE_Merge")
    cars = dict(per_track(frame))

    def first_frame_past(track_id: int, x: float) -> int:
        track = cars[track_id]
        return int(track.frame_id[track.x >= x].iloc[0])

    merged = 1050.0  # where the taper ends in the main lane
    assert first_frame_past(2, merged) < first_frame_past(1, merged)
    assert cars[1].speed.min() < 0.8 * cars[1].speed.iloc[0]
    assert cars[2].speed.max() - cars[2].speed.min() < 0.1  # unaffected
    assert first_frame_past(4, merged) < first_frame_past(5, merged)
    assert (np.diff(cars[5].speed) / DT).min() < -2.0
    assert abs(cars[1].y.iloc[0] - 1000.0) > 10 and abs(cars[2].y.iloc[0] - 1000.0) < 0.5


def test_the_roundabout_has_one_car_that_stops_to_yield_and_one_that_enters_ahead() -> None:
    # ids as in data/sample/README.md: 3 stops for 1 and 2; 5 enters ahead of 4
    frame = tracks("SAMPLE_RoundaboutEntry")
    cars = dict(per_track(frame))
    rest = cars[3][cars[3].speed == 0]
    assert len(rest) >= 30
    start, end = rest.frame_id.min(), rest.frame_id.max()
    radius = np.hypot(rest.x - 1000.0, rest.y - 1000.0)
    assert (radius > 22.0).all(), "waits outside the circle"
    for other in [1, 2]:
        seen = cars[other][cars[other].frame_id.between(start, end)]
        assert (np.hypot(seen.x - 1000.0, seen.y - 1000.0) < 21.0).any(), "passes on the circle"
    assert (np.diff(cars[4].speed) / DT).min() < -2.0
    assert cars[4].speed.min() < 0.6 * cars[4].speed.max()
    assert cars[5].speed.min() > 4.0, "enters without stopping"


def test_the_map_projection_polynomial_matches_pyproj_inverse_utm() -> None:
    """The generator's lat/lon polynomial is the inverse of the UTM projection the readers
    use: projected forward again, every point of its square lands within 1e-8 m (the maps'
    13 decimals of a degree resolve 1.1e-8 m)."""
    spec = importlib.util.spec_from_file_location("make_sample_data", SCRIPT)
    script = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = script  # its dataclasses look their module up there
    try:
        spec.loader.exec_module(script)
    finally:
        del sys.modules[spec.name]
    c, h = script.LONLAT_CENTRE_M, script.LONLAT_HALF_WIDTH_M
    grid = np.linspace(c - h, c + h, 23)
    xs, ys = (a.ravel() for a in np.meshgrid(grid, grid))
    lon, lat = np.array(
        [script.local_to_lonlat(float(x), float(y)) for x, y in zip(xs, ys, strict=True)]
    ).T
    x, y = PROJ(lon, lat)
    assert np.abs(x - ORIGIN[0] - xs).max() < 1e-8
    assert np.abs(y - ORIGIN[1] - ys).max() < 1e-8
