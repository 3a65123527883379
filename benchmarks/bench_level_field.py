"""What a calibrated level *field* would buy over the bank's one scalar delta.

    python benchmarks/bench_level_field.py BANK [--ring-edges 5 10 15] [--ring-m M]
        [--bin-coverage C]

Reads a built bank's calibration references (``BANK/reference/NNNN_revR.npy``, WENO5 +
TVD-RK3 with psi refined) and its stored entries, and compares, at the references' nodes,
three ways of choosing the level that {V_bank <= level} must reach to contain the
reference BRT at the bank's coverage (99.5 %):

* ``scalar``: one delta for the whole bank (what ``build-bank`` records and queries use);
* ``(vR, vH)``: one delta per speed node pair;
* ``(ring, vR, vH)``: one per speed node pair and ring of max(|px|, |py|) (``--ring-edges``,
  m): the misses concentrate far from the robot (RESULTS.md), so the near field needs a
  much smaller level than the far field.

Each of these is pooled per bin: the largest of the sampled entries' own 99.5 %
quantiles, so that every sampled entry is covered at >= 99.5 % in every bin. Then

* ``fitted field``: what ``build-bank`` records (:func:`~bayesbrt_cli.reach.levels.
  fit_level_field`, rings of ``--ring-m`` = reach.level_field_ring_m and (vR, vH) nodes):
  the misses allocated across bins where they cost least, each sampled entry at >= 99.5 %
  overall and every bin at >= ``--bin-coverage``.

For each entry the table gives the volume {V <= level} over-approximates the reference
by, and (``left out``) the coverage and over-approximation when that entry's field comes
from the *other* sampled entries only: whether the field generalises beyond its sample.
Pure numpy; about a minute per entry on the paper grid.
"""

from __future__ import annotations

import argparse
import platform
import sys
from pathlib import Path

import numpy as np

from bayesbrt_cli.errors import BankError
from bayesbrt_cli.formats.bank import SOLVER_REVISION, load_bank
from bayesbrt_cli.reach.calibrate import values_at_reference_nodes
from bayesbrt_cli.reach.grid import Grid
from bayesbrt_cli.reach.levels import fit_level_field


def _bins(ref_grid: Grid, ring_edges_m: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(N,) flat bin index of every reference node for the (vR, vH) and the
    (ring, vR, vH) partitions, in the reference's C order."""
    px, py, _, vr, vh = (ref_grid.axis(i) for i in range(5))
    ring = np.digitize(np.maximum(np.abs(px)[:, None], np.abs(py)[None, :]), ring_edges_m)
    n_vr, n_vh = len(vr), len(vh)
    speed = np.arange(n_vr * n_vh).reshape(1, 1, 1, n_vr, n_vh)
    shape = ref_grid.shape
    by_speed = np.broadcast_to(speed, shape).ravel()
    by_ring = ring[:, :, None, None, None] * (n_vr * n_vh) + speed
    return by_speed, np.broadcast_to(by_ring, shape).ravel()


def _quantiles(values: np.ndarray, inside: np.ndarray, bins: np.ndarray, n_bins: int, q: float):
    """(n_bins,) per-bin ``q`` quantile of ``values`` over the reference BRT's nodes (0 where
    a bin has none), never below 0."""
    out = np.zeros(n_bins)
    v, b = values[inside], bins[inside]
    order = np.argsort(b, kind="stable")
    v, b = v[order], b[order]
    starts = np.searchsorted(b, np.arange(n_bins), side="left")
    ends = np.searchsorted(b, np.arange(n_bins), side="right")
    for k in range(n_bins):
        if ends[k] > starts[k]:
            out[k] = max(0.0, float(np.quantile(v[starts[k] : ends[k]], q, method="higher")))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bank", type=Path)
    parser.add_argument("--ring-edges", type=float, nargs="+", default=[5.0, 10.0, 15.0])
    parser.add_argument("--ring-m", type=float, default=None, help="default: the bank's")
    parser.add_argument("--bin-coverage", type=float, default=None, help="default: the bank's")
    args = parser.parse_args()

    try:
        bank = load_bank(args.bank)
    except BankError as err:
        sys.exit(str(err))
    m = bank.manifest
    cal = m.get("calibration", {})
    if not cal.get("entries"):
        sys.exit(
            f"{args.bank}/manifest.json: no calibration entries (reach.calibration_entries = 0?)"
        )
    coverage = float(cal["coverage"])
    reach = m["config"]["reach"]
    ring_m = args.ring_m if args.ring_m is not None else reach.get("level_field_ring_m", 2.5)
    bin_cov = (
        args.bin_coverage
        if args.bin_coverage is not None
        else reach.get("level_field_bin_coverage", 0.98)
    )
    grid = bank.grid
    ref_grid = Grid(grid.lo, grid.hi, tuple(cal["reference"]["shape"]), grid.periodic)
    by_speed, by_ring = _bins(ref_grid, tuple(args.ring_edges))
    n_speed = int(by_speed.max()) + 1
    n_ring = int(by_ring.max()) + 1

    per_entry = []
    for acc in cal["entries"]:
        k = int(acc["entry"])
        path = args.bank / "reference" / f"{k:04d}_rev{SOLVER_REVISION}.npy"
        if not path.is_file():
            sys.exit(f"{path}: missing (a bank of another solver revision?); rerun build-bank")
        reference = np.load(path, allow_pickle=False).ravel()
        values = np.asarray(bank.values(k), dtype=np.float32)  # checksummed, decoded
        coarse = values_at_reference_nodes(values, grid, ref_grid)
        inside = reference <= 0
        per_entry.append(
            {
                "entry": k,
                "coarse": coarse,
                "inside": inside,
                "n_ref": int(inside.sum()),
                "q_scalar": max(0.0, float(np.quantile(coarse[inside], coverage, method="higher"))),
                "q_speed": _quantiles(coarse, inside, by_speed, n_speed, coverage),
                "q_ring": _quantiles(coarse, inside, by_ring, n_ring, coverage),
            }
        )

    def over(e, level_per_node):
        return float((e["coarse"] <= level_per_node).sum() / e["n_ref"] - 1.0)

    def covered(e, level_per_node):
        return float((e["coarse"][e["inside"]] <= level_per_node[e["inside"]]).mean())

    print(f"bank {args.bank}: grid {list(grid.shape)}, reference {list(ref_grid.shape)}, "
          f"coverage {coverage}, ring edges {args.ring_edges} m; {platform.node()}")  # fmt: skip
    print()
    print(
        "| entry | box | scalar delta: over-approx. | (vR, vH) field | (ring, vR, vH) field "
        "| (ring, vR, vH) field, entry left out: coverage / over-approx. "
        f"| fitted field ({ring_m:g} m rings): coverage / over-approx. "
        "| fitted field, entry left out: coverage / over-approx. |"
    )
    print("| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    scalar = max(e["q_scalar"] for e in per_entry)
    f_speed = np.max([e["q_speed"] for e in per_entry], axis=0)
    f_ring = np.max([e["q_ring"] for e in per_entry], axis=0)

    def fitted(entries):
        field, _ = fit_level_field(
            [e["coarse"] for e in entries], [e["inside"] for e in entries],
            ref_grid, grid, ring_m, coverage, bin_cov,
        )  # fmt: skip
        return np.broadcast_to(field[:, :, None], ref_grid.shape).ravel()

    f_fit = fitted(per_entry)
    for i, e in enumerate(per_entry):
        others = [o for j, o in enumerate(per_entry) if j != i]
        loo = np.max([o["q_ring"] for o in others], axis=0)[by_ring] if others else None
        loo_fit = fitted(others) if others else None
        box = ", ".join(f"{x:g}" for x in bank.boxes[e["entry"]])
        loo_text = f"{covered(e, loo):.2%} / {over(e, loo):+.0%}" if loo is not None else "-"
        loo_fit_text = (
            f"{covered(e, loo_fit):.2%} / {over(e, loo_fit):+.0%}" if loo_fit is not None else "-"
        )
        print(
            f"| {e['entry']} | [{box}] | {scalar:.2f} m: {over(e, np.full(1, scalar)):+.0%} "
            f"| {over(e, f_speed[by_speed]):+.0%} | {over(e, f_ring[by_ring]):+.0%} | {loo_text} "
            f"| {covered(e, f_fit):.2%} / {over(e, f_fit):+.1%} | {loo_fit_text} |"
        )
    used = f_ring[f_ring > 0]
    print()
    print(f"(ring, vR, vH) field: {n_ring} bins, level {used.min():.2f}-{used.max():.2f} m "
          f"where the references have BRT nodes; scalar {scalar:.2f} m")  # fmt: skip


if __name__ == "__main__":
    main()
