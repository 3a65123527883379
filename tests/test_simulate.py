"""The closed-loop simulated study: collision detection, the safety filter against a
worst-case human, belief under an unmodeled human, determinism, bad input, the stage."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bayesbrt_cli.cli import app
from bayesbrt_cli.config import config_from_dict, load_config
from bayesbrt_cli.formats.bank import load_bank
from bayesbrt_cli.reach.target import box_signed_distance
from bayesbrt_cli.simulate import human_type, make_scene, run_interaction
from bayesbrt_cli.simulate.loop import footprints_overlap, relative_state
from bayesbrt_cli.simulate.robot import safety_filter
from bayesbrt_cli.stages.build_bank import build_bank

REPO = Path(__file__).resolve().parents[1]
SIZES = (4.6, 1.8, 4.6, 1.8)  # the footprints: length_r, width_r, length_h, width_h (m)


def _tiny_config(**simulation):
    """The tiny grid with the study's human model (configs/simulation.toml) and a short
    interaction."""
    data = tomllib.loads((REPO / "configs" / "simulation.toml").read_text())
    data["reach"] = {
        **tomllib.loads((REPO / "configs" / "tiny.toml").read_text())["reach"],
        "level_target_floor_m": 0.5,  # the study's
    }
    data["simulation"] = {**data.get("simulation", {}), "duration_s": 4.0, **simulation}
    return config_from_dict(data)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    cfg = _tiny_config()
    folder = tmp_path_factory.mktemp("simbank") / "bank"
    build_bank(cfg, folder, progress=False)
    return cfg, load_bank(folder, cfg)


# --------------------------------------------------------------------------- collisions


def test_a_collision_is_detected_exactly_when_the_footprints_overlap() -> None:
    rng = np.random.default_rng(3)
    robot = np.array([10.0, -4.0, 0.7, 5.0])
    humans = [
        np.array([*(robot[:2] + rng.uniform(-7, 7, 2)), rng.uniform(-math.pi, math.pi), 5.0])
        for _ in range(400)
    ]
    x = np.stack([relative_state(robot, h) for h in humans])
    reference = np.asarray(box_signed_distance(x[:, 0], x[:, 1], x[:, 2], *SIZES))
    hits = 0
    for human, ref in zip(humans, reference, strict=True):
        if abs(ref) < 1e-6:
            continue
        overlap = footprints_overlap(robot, human, *SIZES)
        assert overlap == (ref < 0), (human, ref)
        hits += overlap
    assert 20 < hits < 380
    # cars side by side 2.1 m apart (real passes) are not a collision; 1.7 m apart are
    beside = robot + np.array([-2.1 * math.sin(0.7), 2.1 * math.cos(0.7), 0.0, 0.0])
    assert not footprints_overlap(robot, beside, *SIZES)
    close = robot + np.array([-1.7 * math.sin(0.7), 1.7 * math.cos(0.7), 0.0, 0.0])
    assert footprints_overlap(robot, close, *SIZES)


# --------------------------------------------------------------------------- safety filter


def test_the_safety_filter_keeps_a_worst_case_human_out_of_the_target_from_the_brt_boundary(
    tiny,
) -> None:
    from bayesbrt_cli.reach.levels import reference_grid
    from bayesbrt_cli.reach.query import interpolate
    from bayesbrt_cli.simulate.escape import escape_trials

    cfg, bank = tiny
    grid = bank.grid
    values = np.asarray(bank.values(0), np.float32)
    band = cfg.simulation.safety_band_m
    reference = np.load(bank.folder / "reference" / "0000_rev2.npy")
    ref_grid = reference_grid(grid, cfg.reach.reference_psi_factor)
    assert ref_grid.shape == reference.shape
    rng = np.random.default_rng(11)
    starts = []
    while len(starts) < 10:
        s = np.array(
            [
                rng.uniform(-8, 8),
                rng.uniform(-6, 6),
                rng.uniform(-3, 3),
                rng.uniform(2, 8),
                rng.uniform(2, 8),
            ]
        )
        level = bank.level.at(grid, s[None])[0]  # the calibrated level field there
        on_layer = level < bank.value_at(0, s[None])[0] <= level + band
        # and safe by the reference too: the calibration lets 0.5 % of the reference BRT
        # lie outside {V <= level} (measured in build-bank); the filter is tested beyond it
        if on_layer and interpolate(reference, ref_grid, s[None])[0] > 0:
            starts.append(s)
    trials = escape_trials(
        values, grid, bank.level, bank.dynamics, SIZES, bank.boxes[0], np.array(starts), band,
        decision_s=0.05, duration_s=cfg.reach.horizon_s, lookahead=False, substep_s=0.05,
    )  # fmt: skip
    assert trials.n_collided == 0 and (trials.min_distance_m > 0).all()


def test_from_just_outside_the_calibrated_set_near_the_corners_the_filter_never_collides(
    tiny,
) -> None:
    """The grid-artefact test (docs/simulate.md): footprints at most 1 m apart near a
    corner, V just above the calibrated level (the filter's inside test says "outside"), a planner
    driving at the human, the filter deciding every 0.1 s (the study's) and holding its
    control in between, the optimal disturbance of the full box, for the bank's horizon.
    The starts are also outside the reference's BRT: the calibration lets 0.5 % of the
    reference BRT lie outside {V <= level} (build-bank measures and reports it), and the
    two draws of 60 that fall there are the only ones that collide. With the study's
    settings (band 0.5 m, look-ahead) no start collides; the bare switch at the BRT's
    boundary (band 0, no look-ahead) collides from some, so the check can fail."""
    from bayesbrt_cli.reach.levels import reference_grid
    from bayesbrt_cli.reach.query import interpolate
    from bayesbrt_cli.simulate.escape import corner_starts, escape_trials

    cfg, bank = tiny
    assert cfg.reach.level_target_floor_m > 0 and cfg.simulation.filter_lookahead
    box = np.asarray(cfg.reach.full_box, float)
    full = bank.lookup(box)
    values = np.asarray(bank.values(full), np.float32)
    reference = np.load(bank.folder / "reference" / f"{full:04d}_rev2.npy")
    ref_grid = reference_grid(bank.grid, cfg.reach.reference_psi_factor)
    starts = corner_starts(
        values, bank.grid, bank.level, SIZES, 60, np.random.default_rng(5), max_distance_m=1.0
    )
    assert len(starts) == 60
    starts = starts[interpolate(reference, ref_grid, starts) > 0]
    assert len(starts) >= 50

    def collisions(band: float, lookahead: bool) -> int:
        return escape_trials(
            values, bank.grid, bank.level, bank.dynamics, SIZES, box, starts, band,
            decision_s=0.1, duration_s=cfg.reach.horizon_s, lookahead=lookahead,
        ).n_collided  # fmt: skip

    assert collisions(cfg.simulation.safety_band_m, True) == 0
    assert collisions(0.0, False) > 0


def test_the_filter_engages_for_a_planner_that_drives_straight_at_the_human(tiny) -> None:
    """A planner that aims at the human at full throttle collides on its own; behind the
    filter it is overridden (SOR > 0) and does not collide with a human holding its
    course."""
    from bayesbrt_cli.reach.dynamics import state_derivative

    cfg, bank = tiny
    grid, dyn = bank.grid, bank.dynamics
    full = bank.lookup(np.asarray(cfg.reach.full_box, float))
    values = np.asarray(bank.values(full), np.float32)

    def drive(filtered: bool) -> tuple[int, bool]:
        x = np.array([9.0, 1.5, math.pi, 6.0, 3.0])  # the human ahead, oncoming, offset
        overrides = 0
        for _ in range(60):  # 3 s in 0.05 s steps
            aim = (3.0, float(np.clip(math.atan2(x[1], x[0]), -0.5, 0.5)))
            control, active = aim, False
            if filtered:
                level = float(bank.level.at(grid, x[None])[0])
                control, active, _ = safety_filter(
                    values, grid, dyn, x, level, cfg.simulation.safety_band_m, aim
                )
            overrides += active
            beta = math.atan(dyn.lr_m / (dyn.lr_m + dyn.lf_m) * math.tan(control[1]))
            x = x + 0.05 * np.asarray(state_derivative(tuple(x), control[0], beta, 0.0, 0.0, dyn))
            x[3:] = np.clip(x[3:], 0.0, dyn.v_max_mps)
            if float(box_signed_distance(x[0], x[1], x[2], *SIZES)) <= 0.0:
                return overrides, True
        return overrides, False

    assert drive(filtered=False) == (0, True)  # the planner alone hits the human
    overrides, collided = drive(filtered=True)
    assert overrides > 0 and not collided


def test_the_run_key_changes_when_the_planners_settings_change(tiny, tmp_path: Path) -> None:
    from bayesbrt_cli.stages.simulate import run_row

    cfg, bank = tiny
    cfg = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, duration_s=0.3))
    row = tmp_path / "rows" / "highway__modeled__full.parquet"

    def run(c) -> int:
        run_row("highway", "modeled", "full", bank, c, tmp_path, 1, progress=False)
        return row.stat().st_mtime_ns

    first = run(cfg)
    assert run(cfg) == first  # the same settings: reused
    changes = [
        {"planner_safety_margin_m": 1.5},
        {"planner_beta": 5.0},
    ]
    stamps = [first]
    for change in changes:
        other = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, **change))
        stamps.append(run(other))
    weights = tuple(2 * w for w in cfg.human.robot_weights)
    stamps.append(
        run(dataclasses.replace(cfg, human=dataclasses.replace(cfg.human, robot_weights=weights)))
    )
    assert len(set(stamps)) == len(stamps)  # each planner setting recomputed the row


# --------------------------------------------------------------------------- the loop


def test_an_unmodeled_human_drives_the_bayesian_belief_toward_low_beta(tiny) -> None:
    cfg, bank = tiny
    scene = make_scene("highway", cfg.simulation, 0)
    r = run_interaction(scene, human_type("unmodeled", cfg.simulation), "bayes", bank, cfg, (0, 1))
    betas = r.beliefs.reshape(len(r.beliefs), 2, -1).sum(1)  # (steps, betas)
    start, end = betas[0], betas[-1]
    assert np.allclose(start, 1.0 / 3.0, atol=1e-5)  # the prior, before a full window
    assert end[-1] < 0.2 and end[:-1].sum() > 0.8, end  # beta = 20 rejected
    assert np.all(np.abs(np.diff(r.human_controls, axis=0)) < 1e-12)  # constant controls


def test_runs_are_deterministic_for_a_seed(tiny) -> None:
    cfg, bank = tiny
    scene = make_scene("roundabout", cfg.simulation, 2)
    noisy = human_type("noisy", cfg.simulation)
    a = run_interaction(scene, noisy, "bayes", bank, cfg, (0, 7))
    b = run_interaction(
        make_scene("roundabout", cfg.simulation, 2), noisy, "bayes", bank, cfg, (0, 7)
    )
    for name in ("robot_states", "human_states", "values", "overrides", "beliefs", "boxes"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.reward == b.reward and a.collision_step == b.collision_step
    other = run_interaction(scene, noisy, "bayes", bank, cfg, (0, 8))
    assert not np.array_equal(a.human_controls, other.human_controls)  # the seed matters
    again = make_scene("roundabout", cfg.simulation, 2)
    np.testing.assert_array_equal(again.human_start, scene.human_start)
    assert not np.array_equal(
        make_scene("roundabout", cfg.simulation, 3).human_start, scene.human_start
    )


def test_the_stage_writes_the_rows_and_a_rerun_reuses_them(tiny, tmp_path: Path) -> None:
    from bayesbrt_cli.stages.simulate import simulate

    cfg, bank = tiny
    cfg = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, duration_s=2.0))
    summary = simulate(
        "highway", "modeled", ["full", "bayes"], tmp_path, cfg, bank.folder, n=2, progress=False
    )
    assert [r["monitor"] for r in summary.rows] == ["full", "bayes"]
    assert all(r["interactions"] == 2 and 0 <= r["sor_pct"] <= 100 for r in summary.rows)
    assert np.isfinite(summary.rows[0]["rip_mean_pct"])
    assert summary.summary_md == tmp_path / "summary.md"
    row = tmp_path / "rows" / "highway__modeled__full.parquet"
    stamp = row.stat().st_mtime_ns
    for name in ("summary.md", "summary.parquet", "figures/highway__modeled__00_trajectories.png"):
        assert (tmp_path / name).exists(), name
    simulate(
        "highway", "modeled", ["full", "bayes"], tmp_path, cfg, bank.folder, n=2, progress=False
    )
    assert row.stat().st_mtime_ns == stamp


def test_rows_made_with_another_bank_are_recomputed(tiny, tmp_path: Path) -> None:
    """The same config against a bank with other values (a rebuilt or replaced folder) must
    not reuse the rows: their run key names the bank's entry checksums and level."""
    from bayesbrt_cli.stages.simulate import run_row

    cfg, bank = tiny
    sim = dataclasses.replace(cfg.simulation, duration_s=0.3, figure_interactions=1)
    cfg = dataclasses.replace(cfg, simulation=sim)
    row = tmp_path / "rows" / "highway__modeled__full.parquet"
    run_row("highway", "modeled", "full", bank, cfg, tmp_path, 1, progress=False)
    stamp = row.stat().st_mtime_ns
    run_row("highway", "modeled", "full", bank, cfg, tmp_path, 1, progress=False)
    assert row.stat().st_mtime_ns == stamp  # same bank: reused
    # a bank built under another [reach] (same study config otherwise): another run key
    other = dataclasses.replace(bank, manifest={**bank.manifest, "config_hash": "another"})
    run_row("highway", "modeled", "full", other, cfg, tmp_path, 1, progress=False)
    assert row.stat().st_mtime_ns != stamp  # another bank: recomputed


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scene", "parking", "--human", "modeled"], "'parking' is not one of"),
        (["--scene", "highway", "--human", "drunk"], "'drunk' is not one of"),
        (["--scene", "highway", "--human", "noisy", "--monitors", "full,oracle"], "'oracle'"),
        (
            ["--scene", "highway", "--human", "noisy", "--n", "0"],
            "--n must be an integer >= 1, got 0",
        ),
        (["--human", "noisy"], "simulate needs --scene"),
    ],
)
def test_bad_simulate_options_give_one_clear_message(
    args: list[str], message: str, tmp_path: Path
) -> None:
    result = CliRunner().invoke(app, ["simulate", *args, "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output
    # one message: the command's error line, or Typer's for an option's fixed choices
    assert result.output.count("error:") + result.output.count("Invalid value") == 1


@pytest.mark.parametrize(
    ("section", "quoted"),
    [
        ({"interactions": 0}, "simulation.interactions must be an integer >= 1, got 0"),
        ({"human_role": "boss"}, "'boss'"),
        ({"safety_band_m": -1.0}, "-1.0"),
        ({"unmodeled_accel_lo_mps2": 2.0, "unmodeled_accel_hi_mps2": 1.0}, "must not exceed"),
        ({"noisy_beta": 0.0}, "simulation.noisy_beta"),
    ],
)
def test_bad_simulation_config_values_are_quoted(
    section: dict, quoted: str, tmp_path: Path
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(
        "[simulation]\n" + "\n".join(f"{k} = {v!r}".replace("'", '"') for k, v in section.items())
    )
    result = CliRunner().invoke(
        app,
        [
            "simulate",
            "--scene",
            "highway",
            "--human",
            "noisy",
            "--out",
            str(tmp_path / "o"),
            "--config",
            str(path),
        ],
    )
    assert result.exit_code == 2 and quoted.replace("'", '"') in result.output.replace("'", '"'), (
        result.output
    )
    assert "Traceback" not in result.output
    assert load_config(None).simulation.interactions == 20


def test_a_bad_recipe_gives_one_clear_message(tmp_path: Path) -> None:
    recipe = tmp_path / "r.toml"
    recipe.write_text('[simulation]\nout = "x"\n[[rows]]\nscene = "moon"\nhuman = "modeled"\n')
    result = CliRunner().invoke(app, ["simulate", "--recipe", str(recipe)])
    assert result.exit_code == 2 and "unknown scene 'moon'" in result.output, result.output
    assert "Traceback" not in result.output


def test_the_simulation_numerics_import_no_io_or_plotting_library() -> None:
    import ast

    forbidden = {"pandas", "pyarrow", "matplotlib", "typer", "tqdm", "joblib"}
    for name in ("scenes", "humans", "robot", "loop", "tables"):
        tree = ast.parse((REPO / "bayesbrt_cli" / "simulate" / f"{name}.py").read_text())
        imported = {
            (node.module if isinstance(node, ast.ImportFrom) else a.name).split(".")[0]
            for node in ast.walk(tree)
            if isinstance(node, ast.Import | ast.ImportFrom)
            for a in (node.names if isinstance(node, ast.Import) else [node])
            if not isinstance(node, ast.ImportFrom) or node.module
        }
        assert not imported & forbidden, name


def test_a_bank_of_an_older_solver_revision_is_solved_again_before_the_study(
    tiny, tmp_path: Path
) -> None:
    """`simulate` reuses a bank it finds, but not one solved by an older solver revision:
    its entries are solved again (their sidecars say the revision) before the study."""
    import json
    import shutil

    from bayesbrt_cli.formats.bank import SOLVER_REVISION
    from bayesbrt_cli.stages.simulate import open_study_bank

    cfg, bank = tiny
    folder = tmp_path / "bank"
    shutil.copytree(bank.folder, folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["solver"]["revision"] = SOLVER_REVISION - 1
    (folder / "manifest.json").write_text(json.dumps(manifest))
    sidecar = folder / "entries" / "0000.json"
    info = json.loads(sidecar.read_text())
    info["solver_revision"] = SOLVER_REVISION - 1
    sidecar.write_text(json.dumps(info))
    stale_mtime = (folder / "entries" / "0000.npy").stat().st_mtime_ns

    reopened = open_study_bank(folder, tmp_path, cfg, progress=False)
    assert reopened.manifest["solver"]["revision"] == SOLVER_REVISION
    assert json.loads(sidecar.read_text())["solver_revision"] == SOLVER_REVISION
    assert (folder / "entries" / "0000.npy").stat().st_mtime_ns != stale_mtime  # re-solved
    np.testing.assert_array_equal(
        np.asarray(reopened.values(0), np.float32), np.asarray(bank.values(0), np.float32)
    )


def test_the_loops_vehicle_steps_are_the_choice_sets_rollouts() -> None:
    """The closed loop moves the cars with one float64 Euler step at a time
    (loop.unicycle_step, loop.bicycle_step); the human model predicts them with the
    compiled float32 rollouts (choice.unicycle_rollout, bicycle_rollout). They are one
    model: the same states to float32 precision over a 2 s horizon."""
    from bayesbrt_cli.human.choice import bicycle_rollout, unicycle_rollout
    from bayesbrt_cli.simulate.loop import bicycle_step, unicycle_step

    rng = np.random.default_rng(3)
    dt, v_max, lr, lf = 0.1, 14.0, 1.7, 1.1
    for _ in range(5):
        state = np.array(
            [*rng.uniform(-20, 20, 2), rng.uniform(-math.pi, math.pi), rng.uniform(0, 12)]
        )
        controls = np.stack([rng.uniform(-4, 3, 20), rng.uniform(-0.5, 0.5, 20)], axis=1)
        predicted = np.asarray(unicycle_rollout(state, controls, dt, v_max))
        predicted_r, _ = bicycle_rollout(state, controls, dt, v_max, lr, lf)
        x_h = x_r = state
        for j, u in enumerate(controls):
            x_h, x_r = unicycle_step(x_h, u, dt, v_max), bicycle_step(x_r, u, dt, v_max, lr, lf)
            np.testing.assert_allclose(x_h, predicted[j], atol=2e-4)
            np.testing.assert_allclose(x_r, np.asarray(predicted_r)[j], atol=2e-4)
