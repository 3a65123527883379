"""Route hypotheses from the map: the routes a monitor may assume for the human
come from the lanelet it is in and the map's successors, never from its recorded route."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest

from bayesbrt_cli.adapters import configured_monitor_trace
from bayesbrt_cli.config import Config, HumanConfig, config_from_dict
from bayesbrt_cli.errors import ConfigError
from bayesbrt_cli.interaction.lanelet_map import (
    load_lanelet_map,
    match_points_to_lanelets,
    successor_chains,
)
from bayesbrt_cli.stages.ingest import ingest

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"


def _graph(successors: dict[int, tuple[int, ...]], length_m: float = 30.0):
    """A stand-in map: only the successor graph and the lanelets' lengths."""
    return SimpleNamespace(
        successors=successors, lanelet=lambda i: SimpleNamespace(length_m=length_m)
    )


def test_successor_chains_branch_at_every_fork_and_stop_once_far_enough() -> None:
    # 1 -> 2 -> {3, 4}; 3 -> 5; 4 ends; 5 -> 1 (a loop back)
    g = _graph({1: (2,), 2: (4, 3), 3: (5,), 5: (1,)})
    assert successor_chains(g, 1, ahead_m=200.0) == [(1, 2, 3, 5), (1, 2, 4)]
    assert successor_chains(g, 1, ahead_m=50.0) == [(1, 2, 3), (1, 2, 4)]  # 60 m covered
    assert successor_chains(g, 1, ahead_m=20.0) == [(1, 2)]
    assert successor_chains(g, 4, ahead_m=100.0) == [(4,)]  # no successor
    assert successor_chains(g, 1, ahead_m=200.0, max_chains=1) == [(1, 2, 3, 5)]


@pytest.fixture(scope="module")
def sample_ingest(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("routes") / "ingest"
    ingest(
        [SAMPLE / "recorded_trackfiles"], out, Config(), maps_dir=SAMPLE / "maps", progress=False
    )
    return out


def test_the_humans_lanelet_at_a_frame_is_matched_from_that_frame_alone(
    sample_ingest: Path,
) -> None:
    frames = pads.dataset(sample_ingest / "frames.parquet").to_table().to_pandas()
    for scenario in ("SAMPLE_Merge", "SAMPLE_RoundaboutEntry"):
        lmap = load_lanelet_map(SAMPLE / "maps" / f"{scenario}.osm")
        rows = frames[frames["interaction_id"].str.startswith(scenario)]
        idx = match_points_to_lanelets(
            lmap, rows[["human_x_m", "human_y_m"]].to_numpy(), rows["human_psi_rad"].to_numpy()
        )
        ids = np.array([ll.lanelet_id for ll in lmap.lanelets])
        alone = np.where(idx >= 0, ids[np.maximum(idx, 0)], -1)
        stored = rows["human_lanelet_id"].to_numpy()
        matched = alone >= 0
        assert matched.mean() > 0.9
        np.testing.assert_array_equal(stored[matched], alone[matched])


def test_every_stored_hypothesis_follows_the_maps_successors(sample_ingest: Path) -> None:
    routes = pq.read_table(sample_ingest / "route_hypotheses.parquet").to_pandas()
    frames = pads.dataset(sample_ingest / "frames.parquet").to_table().to_pandas()
    assert set(frames["human_lanelet_id"][frames["human_lanelet_id"] >= 0]) <= set(
        routes["lanelet_id"]
    )
    for scenario, group in routes.groupby("scenario"):
        lmap = load_lanelet_map(SAMPLE / "maps" / f"{scenario}.osm")
        for r in group.itertuples(index=False):
            chain = list(r.lanelet_ids)
            assert chain[0] == r.lanelet_id
            assert all(
                b in lmap.successors.get(a, ()) for a, b in zip(chain, chain[1:], strict=False)
            )
            assert len(r.x_m) == len(r.y_m) >= 2


def test_the_map_hypotheses_ignore_the_recorded_route_and_the_box_is_their_union(
    sample_ingest: Path,
) -> None:
    from bayesbrt_cli.adapters import route_paths
    from bayesbrt_cli.evaluate import interaction_trace
    from bayesbrt_cli.formats.ingest import (
        load_interactions,
        pair_trajectory,
        read_interaction_data,
    )

    cfg = Config(human=HumanConfig(route_source="map"))
    rows, paths = load_interactions(sample_ingest, cfg)
    data = read_interaction_data(sample_ingest, rows.head(4), paths)
    d = next(x for x in data if x.human_routes)
    # the sample's map has no splits: a second and third hypothesis per lanelet, the
    # first one shifted by a lane either side (three slots: padded to four inside)
    d = dataclasses.replace(
        d,
        human_routes={
            k: [v[0], v[0] + [0.0, 3.5], v[0] - [0.0, 3.5]] for k, v in d.human_routes.items()
        },
    )
    slots = route_paths(d, cfg)
    on_map = np.asarray(d.frames["human_lanelet_id"]) >= 0
    assert on_map.any() and len(slots) >= 2  # a union of several
    # a recorded route that says something else entirely changes no frame on the map
    elsewhere = dataclasses.replace(d, human_path_xy_m=d.human_path_xy_m + 500.0)
    for a, b in zip(slots, route_paths(elsewhere, cfg), strict=True):
        np.testing.assert_array_equal(a[on_map], b[on_map])
    # the slots share one game per frame; each alone, run as its own trace, gives the
    # same boxes, and the guarded box is exactly their union
    trace = interaction_trace(d, cfg, ("bayes",), 0.1)
    alone = np.stack(
        [
            configured_monitor_trace(
                dataclasses.replace(pair_trajectory(d, 0.1), human_local_paths=paths_k),
                cfg,
                ("bayes",),
            ).boxes["bayes"]
            for paths_k in slots
        ]
    )  # (K, S, 4)
    union = np.stack([alone[..., 0].min(0), alone[..., 1].max(0)], axis=1)
    union = np.concatenate([union, alone[..., 2:3].min(0), alone[..., 3:4].max(0)], axis=1)
    np.testing.assert_allclose(trace.boxes["bayes"], union, rtol=0, atol=1e-6)
    assert not np.allclose(union, alone[0])  # the other slots widen it somewhere


def test_each_slot_holds_its_lanelets_hypothesis_the_last_repeated_and_never_the_recorded_path(
    sample_ingest: Path,
) -> None:
    """Slot k at a frame is the k-th hypothesis of the frame's lanelet (its last one where
    it has fewer); a frame in no lanelet holds the last lanelet before it, and before any
    every slot is the straight line along the human's heading: the rule of
    route_hypothesis_paths, checked against local_paths frame by frame."""
    from bayesbrt_cli.adapters import route_paths
    from bayesbrt_cli.formats.ingest import load_interactions, read_interaction_data
    from bayesbrt_cli.human.paths import heading_paths, local_paths

    cfg = Config(human=HumanConfig(route_source="map"))
    h = cfg.human
    rows, paths = load_interactions(sample_ingest, cfg)
    d = read_interaction_data(sample_ingest, rows.head(1), paths)[0]
    n = len(d.frames["frame_id"])
    i = np.arange(n)
    lanelets = np.select([i < n // 6, i < n // 3, i < 2 * n // 3], [-1, 11, 22], -1)
    held = np.select([i < n // 6, i < n // 3], [-1, 11], 22)
    line = np.stack([d.frames["human_x_m"], d.frames["human_y_m"]], axis=1)
    routes = {11: [line + [0.0, 1.0]], 22: [line, line + [0.0, 3.5], line - [0.0, 3.5]]}
    d = dataclasses.replace(
        d, frames={**d.frames, "human_lanelet_id": lanelets}, human_routes=routes
    )
    slots = route_paths(d, cfg)
    assert len(slots) == 3
    xy = np.stack([d.frames["human_x_m"], d.frames["human_y_m"]], axis=1)
    psi = np.asarray(d.frames["human_psi_rad"], dtype=np.float64)
    args = (h.path_points, h.path_back_m, h.path_ahead_m)
    for k, slot in enumerate(slots):
        for f in range(n):
            here = (xy[f : f + 1], psi[f : f + 1], *args)
            lines = routes.get(int(held[f]))
            if lines is None:
                one = heading_paths(*here)
            else:
                one = local_paths(lines[min(k, len(lines) - 1)], *here)
            np.testing.assert_allclose(slot[f], one[0], rtol=0, atol=1e-9)
    # the recorded route is never read
    elsewhere = dataclasses.replace(d, human_path_xy_m=d.human_path_xy_m + 500.0)
    for a, b in zip(slots, route_paths(elsewhere, cfg), strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_route_source_is_validated() -> None:
    with pytest.raises(ConfigError, match="route_source"):
        config_from_dict({"human": {"route_source": "future"}}, source="x.toml")
    assert Config().human.route_source == "map"  # the default: what a monitor online knows
    assert Config(human=HumanConfig(route_source="recorded")).hash != Config().hash
