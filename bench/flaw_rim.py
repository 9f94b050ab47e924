"""Where a run's grown sections lie round one planar flaw's rim (the elliptical crack's paper-size
section, docs/case_elliptical_crack.md).

    bin/fx python3 bench/flaw_rim.py results/paper_cases/elliptical_crack

The flaw's frame comes from its own sections (those of step ≤ 0 in the run's last crack file): their
vertices' centroid, the dip axis (of largest spread, oriented to +z), the strike (oriented to +y),
the normal strike × dip (h > 0 on its side), and the semi-axes a, b as the vertices' largest distances
along the dip and the strike. A grown section is placed by its centroid: (s/a, t/b) in the flaw's
plane, h off it, and its rim angle θ = atan2(t/b, s/a), 0° at the upper tip, 90° at the +y side tip,
±180° at the lower tip. Printed per sector of the rim: how many sections, the first step that cut
one, the median of their unit normals (sign chosen with n_x ≥ 0), the largest |h| and the largest
normalised radius √((s/a)² + (t/b)²). With one flaw in the run only.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from paper_runs import polygons_and_steps

from rockfrac_fx.output import section_frames

EDGES = (30.0, 60.0, 120.0, 150.0)     # |θ| [deg] between the sectors of the rim
SECTORS = ("upper tip, |θ| < 30°", "30° ≤ |θ| < 60°", "side tips, 60° ≤ |θ| < 120°", "120° ≤ |θ| < 150°",
           "lower tip, |θ| ≥ 150°")


def rim_positions(polygons: list[np.ndarray], steps: np.ndarray) -> tuple[dict, np.ndarray]:
    """(the flaw's frame, one row per grown section sorted by step: step, s/a, t/b, h, θ [deg],
    n_x, n_y, n_z)."""
    flaws = [p for p, s in zip(polygons, steps, strict=True) if s <= 0]
    if not flaws:
        raise ValueError("the crack file has no flaw sections (step ≤ 0) to take the frame from")
    flaw = np.vstack(flaws)
    centre = flaw.mean(axis=0)
    dip, strike, _ = np.linalg.svd(flaw - centre)[2]
    dip, strike = (dip if dip[2] >= 0 else -dip), (strike if strike[1] >= 0 else -strike)
    normal = np.cross(strike, dip)
    a, b = np.abs((flaw - centre) @ dip).max(), np.abs((flaw - centre) @ strike).max()
    grown = np.asarray(steps) > 0
    centroids, normals = section_frames([p for p, g in zip(polygons, grown, strict=True) if g])
    d = centroids - centre
    u, v = d @ dip / a, d @ strike / b
    normals *= np.where(normals[:, :1] >= 0, 1.0, -1.0)
    rows = np.column_stack([np.asarray(steps)[grown], u, v, d @ normal, np.degrees(np.arctan2(v, u)),
                            normals])
    frame = {"centre": centre, "dip": dip, "strike": strike, "normal": normal, "a": a, "b": b}
    return frame, rows[np.argsort(rows[:, 0], kind="stable")]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("run", help="the run's output directory (its cracks/ folder is read)")
    args = p.parse_args(argv)
    frame, rows = rim_positions(*polygons_and_steps(Path(args.run)))
    print("flaw: " + ", ".join(f"{k} {np.round(v, 3)}" for k, v in frame.items()))
    print(f"{len(rows)} grown sections")
    sector = np.digitize(np.abs(rows[:, 4]), EDGES)
    for k, name in enumerate(SECTORS):
        m = sector == k
        if not m.any():
            print(f"  {name}: none")
            continue
        n = np.median(rows[m, 5:8], axis=0)
        radius = np.hypot(rows[m, 1], rows[m, 2]).max()
        sides = f" ({(rows[m, 4] > 0).sum()} at +y)" if k == 2 else ""
        print(f"  {name}: {m.sum()} sections{sides}, the first at step {int(rows[m, 0].min())}, median "
              f"normal ({n[0]:+.2f}, {n[1]:+.2f}, {n[2]:+.2f}), |h| ≤ {np.abs(rows[m, 3]).max():.3f} m, "
              f"radius ≤ {radius:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
