"""Fit each link of the arm with a few spheres that cover its collision mesh (issue 15; how STORM and cuRobo
describe a robot to a collision cost), and ship them with their measured coverage.

Geometry: the URDF collision geometry of the arm's links as Pinocchio loads it (coal meshes; for the FR3,
example-robot-data's ``panda.urdf``: one STL mesh per link, four boxes per finger, on the Pinocchio model of
``shared.arms.fr3``; for the UR5 (``--arm ur5``), ``ur5_robot.urdf``: one STL mesh per link and ee_link's 1 cm
box, on ``shared.arms.ur5``'s model), with the same kinematics and link frames as the arm's model
(``shared.link_spheres.ARMS``). Every coordinate below is in the link's own frame.

Per link, for k = 1 .. --max-spheres spheres:

1. Points to cover: the mesh vertices, points along every edge and random points on every triangle, at most
   --spacing-mm apart (a coarser set, --fit-spacing-mm, steers the descent).
2. Seeds: k centres at the quantiles of the points along the link's principal axis, --restarts k-means++ seeds,
   and the fit with k - 1 spheres with its largest sphere split in two; each refined by Lloyd's k-means.
3. Radii: every point goes to the sphere it lies deepest in (at first its nearest centre), each radius is the
   farthest of its points, so every point is covered by construction. Descent (Adam) on the centres lowers the
   excess volume (inside the spheres, outside the mesh; Monte Carlo on fixed samples, each sphere's indicator a
   sigmoid so it has a gradient), the radii re-derived after every step; the best step is kept. Then each radius,
   largest first, shrinks to the farthest point no other sphere covers.
4. Spheres are dropped while dropping one (the others grow to cover its points) adds under 1 % of excess; the k
   kept is the smallest whose excess volume is within --tolerance of the best k's, or within --min-gain-m3 of it.

Measured and shipped (with fresh Monte Carlo samples, seed --seed + 1): vertices covered and the farthest vertex
outside the spheres, the same for a denser random sample of the surface, the mesh volume (divergence theorem, or
Monte Carlo for a link of several overlapping parts), the spheres' union volume, the excess volume (inside the
spheres, outside the mesh), the mesh volume the spheres leave uncovered, and how far the spheres reach past the
mesh (protrusion). See docs/link_spheres.md.

    simppi-fit-spheres                      # the shipped shared/data/fr3_link_spheres.json
    simppi-fit-spheres --links panda_link7 --out /tmp/s.json   # one link
    simppi-fit-spheres --compare-primitives  # the shipped spheres against the model's primitives
    simppi-fit-spheres --cover-primitives    # shared/data/fr3_link_spheres_plant.json: each link's
                                                             # mesh and its primitive shapes (the solver's file)
    simppi-fit-spheres --arm ur5             # shared/data/ur5_link_spheres.json
    simppi-fit-spheres --arm ur5 --cover-primitives   # shared/data/ur5_link_spheres_plant.json

With --cover-primitives each link's parts are its mesh and what the MuJoCo plant collides of it: for the FR3 the
primitive collision shapes of panda_collision.urdf (spheres and cylinders), each as a closed polyhedron that
contains it (circumscribed); for the UR5 the geoms of its compiled plant (shared.arms.ur5.UR5().mujoco_model()), where a
mesh collides as its convex hull (read from MuJoCo's own mesh_graph) and the box as itself. So the spheres cover the
union; the record adds random points on the exact shapes' surfaces and how far the worst lies outside the spheres.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
import zlib
from pathlib import Path
from typing import NamedTuple

import numpy as np

from shared.link_spheres import ARMS, FRAME_CONVENTION, plant_spheres_path, spheres_path
from .meshes import collision_parts, surface_points
from .fit import box_of, fit_link, monte_carlo
from .measure import compare_primitives, measure, measure_primitives


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--arm", default="fr3", help=f"arm to fit ({', '.join(sorted(ARMS))})")
    ap.add_argument("--max-spheres", type=int, default=6, help="cap on spheres per link (default 6)")
    ap.add_argument("--tolerance", type=float, default=0.1,
                    help="keep the fewest spheres whose excess volume is within this fraction of the best (0.1)")
    ap.add_argument("--min-gain-m3", type=float, default=1e-5,
                    help="... or within this volume of the best [m^3] (1e-5: 10 cm^3)")
    ap.add_argument("--spacing-mm", type=float, default=2.0, help="surface points to cover, spacing [mm] (2)")
    ap.add_argument("--fit-spacing-mm", type=float, default=6.0,
                    help="surface points the descent sees, spacing [mm] (6)")
    ap.add_argument("--restarts", type=int, default=1, help="k-means++ seeds tried besides the axis seeds (1)")
    ap.add_argument("--steps", type=int, default=80, help="descent steps per seed (80)")
    ap.add_argument("--mc-samples", type=int, default=20000, help="Monte Carlo samples while fitting (20000)")
    ap.add_argument("--measure-samples", type=int, default=400000,
                    help="Monte Carlo samples of the shipped volumes (400000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--links", nargs="*", default=None, help="fit only these links (default: all with geometry)")
    ap.add_argument("--include-base", action="store_true", help="also fit the fixed base link")
    ap.add_argument("--out", type=Path, default=None, help="output JSON (default: the shipped file of --arm)")
    ap.add_argument("--compare-primitives", action="store_true",
                    help="fit nothing: compare the shipped spheres with the model's primitive collision shapes")
    ap.add_argument("--cover-primitives", action="store_true",
                    help="cover each link's mesh and its primitive collision shapes (what the MuJoCo plant "
                         "collides); default output: the plant file the solver loads. With --compare-primitives: "
                         "compare that file")
    args = ap.parse_args(argv)
    if args.compare_primitives:
        from shared.link_spheres import load_link_spheres

        shipped = load_link_spheres(args.arm, path=plant_spheres_path(args.arm) if args.cover_primitives else None)
        res = compare_primitives(args.arm, dict(shipped.links), 20, args.seed)
        print(f"over {res['configurations']} random q: mesh vertices outside the primitives, max "
              f"{res['mesh_outside_primitives_max_m'] * 1e3:.1f} mm; primitives beyond the spheres (and the base "
              f"mesh), max {res['primitives_beyond_spheres_max_m'] * 1e3:.1f} mm, median over q "
              f"{res['primitives_beyond_spheres_median_m'] * 1e3:.1f} mm, 99th percentile of the surface points, max "
              f"over q {res['primitives_beyond_spheres_p99_max_m'] * 1e3:.1f} mm (points above z = 0)")
        print("| link | primitives volume [m^3] | spheres volume [m^3] | its primitives beyond the spheres, max "
              "over q [mm] |\n|---|---|---|---|")
        for n, v in res["primitives_volume_m3"].items():
            sv = shipped.coverage[n]["spheres_volume_m3"] if n in shipped.coverage else float("nan")
            print(f"| {n} | {v:.6f} | {sv:.6f} | {res['primitives_beyond_spheres_by_link_max_m'][n] * 1e3:.1f} |")
        return 0
    if args.max_spheres < 1:
        ap.error(f"--max-spheres = {args.max_spheres}: expected an integer >= 1")
    for flag in ("spacing_mm", "fit_spacing_mm"):
        if not getattr(args, flag) > 0:
            ap.error(f"--{flag.replace('_', '-')} = {getattr(args, flag)}: expected a length > 0")
    out = args.out or (plant_spheres_path(args.arm) if args.cover_primitives else spheres_path(args.arm))
    hulls: list[str] = []
    parts = collision_parts(args.arm, args.include_base, primitives=args.cover_primitives, hulls=hulls)
    for name in hulls:
        print(f"{name}: not a closed mesh: its convex hull is fitted (what MuJoCo collides of it)")
    links = args.links if args.links is not None else list(parts)
    unknown = [name for name in links if name not in parts]
    if unknown:
        ap.error(f"--links {unknown}: expected links with collision geometry, among {list(parts)}")
    flags = argv if argv is not None else sys.argv[1:]
    settings = FitSettings(**{f: getattr(args, f) for f in FitSettings._fields})
    t0 = time.perf_counter()
    result = fit_spheres(args.arm, {name: parts[name] for name in links}, settings, args.cover_primitives,
                         " ".join(["scripts/fit_link_spheres.py"] + [shlex.quote(f) for f in flags]))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out} ({sum(len(s) for s in result['links'].values())} spheres, "
          f"{time.perf_counter() - t0:.1f} s)")
    return 0


class FitSettings(NamedTuple):
    """The fit's settings (the command line's flags of the same names; the defaults are its defaults)."""

    max_spheres: int = 6
    tolerance: float = 0.1
    min_gain_m3: float = 1e-5
    spacing_mm: float = 2.0
    fit_spacing_mm: float = 6.0
    restarts: int = 1
    steps: int = 80
    mc_samples: int = 20000
    measure_samples: int = 400000
    seed: int = 0


def fit_spheres(arm, parts: dict[str, list], settings: FitSettings, cover_primitives: bool, generated_by: str,
                log=None) -> dict:
    """The spheres file (a dict, as written) of the links ``parts`` (name -> closed meshes, collision_parts) of
    ``arm`` (a name of shared.link_spheres.ARMS or an ArmSpec), each fitted as the module docstring says; ``log``
    gets one line per link."""
    from .meshes import arm_label

    log = log or (lambda line: print(line, flush=True))
    result = {
        "arm": arm_label(arm),
        "generated_by": generated_by,
        "frame_convention": FRAME_CONVENTION,
        "links": {},
        "coverage": {},
    }
    st = settings
    for name, link_parts in parts.items():
        t_link = time.perf_counter()
        # one generator per link, so fitting one link alone reproduces its spheres in the full file
        rng = np.random.default_rng([st.seed, zlib.crc32(name.encode())])
        fit_points = np.concatenate([surface_points(m, st.fit_spacing_mm * 1e-3, rng) for m in link_parts])
        cover_points = np.concatenate([surface_points(m, st.spacing_mm * 1e-3, rng) for m in link_parts])
        fits, excess = [], []
        for k in range(1, st.max_spheres + 1):
            spheres = fit_link(link_parts, k, fit_points, cover_points, rng, st.restarts, st.mc_samples,
                               st.steps, fits[-1] if fits else None)
            fits.append(spheres)
            check = monte_carlo(link_parts, *box_of(spheres[:, :3], spheres[:, 3]), st.mc_samples,
                                np.random.default_rng([st.seed + 2, k]))
            excess.append(check.excess(spheres[:, :3], spheres[:, 3]))
        best = min(excess)
        chosen = next(i for i, e in enumerate(excess) if e - best <= max(st.tolerance * best, st.min_gain_m3))
        spheres = fits[chosen]
        # the record's other sample counts scale with --measure-samples (at its default: 100000 surface points,
        # 20000 protrusion points, 40000 points per primitive shape)
        cov = measure(link_parts, spheres, np.random.default_rng([st.seed + 1, zlib.crc32(name.encode())]),
                      st.measure_samples, min(100000, st.measure_samples // 4),
                      min(20000, max(100, st.measure_samples // 20)))
        cov["cover_points"] = int(len(cover_points))
        cov["excess_by_max_spheres_m3"] = excess
        if cover_primitives:
            cov.update(measure_primitives(arm, name, spheres,
                                          np.random.default_rng([st.seed + 3, zlib.crc32(name.encode())]),
                                          min(40000, max(100, st.measure_samples // 10))))
        result["links"][name] = [[float(x) for x in s] for s in spheres]
        result["coverage"][name] = cov
        log(f"{name}: {len(spheres)} spheres, {cov['covered']}/{cov['vertices']} vertices covered, "
            f"surface max outside {cov['surface_max_outside_m'] * 1e3:.4f} mm, mesh {cov['mesh_volume_m3']:.6f} "
            f"spheres {cov['spheres_volume_m3']:.6f} excess {cov['excess_volume_m3']:.6f} m^3 "
            f"(by k: {' '.join(f'{e:.6f}' for e in excess)})"
            + (f", primitives' surface max outside {cov['primitive_surface_max_outside_m'] * 1e3:.4f} mm"
               if cover_primitives else "") + f", {time.perf_counter() - t_link:.1f} s")
    return result


def entry() -> None:
    """Console entry point ``simppi-fit-spheres``."""
    raise SystemExit(main())
