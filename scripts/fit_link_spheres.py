#!/usr/bin/env python3
"""Fit each link of the arm with a few spheres that cover its collision mesh (issue 15; how STORM and cuRobo
describe a robot to a collision cost), and ship them with their measured coverage.

Geometry: the URDF collision geometry of the arm's links as Pinocchio loads it (coal meshes; for the FR3,
example-robot-data's ``panda.urdf``: one STL mesh per link, four boxes per finger, on the Pinocchio model of
``shared.robot_model``; for the UR5 (``--arm ur5``), ``ur5_robot.urdf``: one STL mesh per link and ee_link's 1 cm
box, on ``shared.ur5``'s model), with the same kinematics and link frames as the arm's model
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

    python scripts/fit_link_spheres.py                      # the shipped shared/data/fr3_link_spheres.json
    python scripts/fit_link_spheres.py --links panda_link7 --out /tmp/s.json   # one link
    python scripts/fit_link_spheres.py --compare-primitives  # the shipped spheres against the model's primitives
    python scripts/fit_link_spheres.py --cover-primitives    # shared/data/fr3_link_spheres_plant.json: each link's
                                                             # mesh and its primitive shapes (the solver's file)
    python scripts/fit_link_spheres.py --arm ur5             # shared/data/ur5_link_spheres.json
    python scripts/fit_link_spheres.py --arm ur5 --cover-primitives   # shared/data/ur5_link_spheres_plant.json

With --cover-primitives each link's parts are its mesh and what the MuJoCo plant collides of it: for the FR3 the
primitive collision shapes of panda_collision.urdf (spheres and cylinders), each as a closed polyhedron that
contains it (circumscribed); for the UR5 the geoms of its compiled plant (shared.ur5.UR5().mujoco_model()), where a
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shared.errors import ModelError  # noqa: E402
from shared.link_spheres import ARMS, FRAME_CONVENTION, plant_spheres_path, spheres_path  # noqa: E402


class Mesh(NamedTuple):
    """A closed triangle mesh, outward-oriented: vertices (n, 3) [m], triangles (m, 3) vertex indices."""

    vertices: np.ndarray
    triangles: np.ndarray


# ---------------------------------------------------------------------------------------------------- geometry


def _box_mesh(half: np.ndarray) -> Mesh:
    """The 8 corners and 12 outward triangles of a box of half-extents ``half`` centred at the origin."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    tris = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                     [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return Mesh(signs * np.asarray(half, dtype=np.float64), tris)


def _icosphere(subdivisions: int) -> Mesh:
    """A unit geodesic sphere: the icosahedron, each triangle split in four ``subdivisions`` times, its vertices
    pushed onto the unit sphere; outward triangles."""
    g = (1.0 + 5.0 ** 0.5) / 2.0
    v = [(-1, g, 0), (1, g, 0), (-1, -g, 0), (1, -g, 0), (0, -1, g), (0, 1, g), (0, -1, -g), (0, 1, -g),
         (g, 0, -1), (g, 0, 1), (-g, 0, -1), (-g, 0, 1)]
    verts = [np.array(x, dtype=np.float64) / np.linalg.norm(x) for x in v]
    tris = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
            (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11),
            (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    for _ in range(subdivisions):
        mid: dict[tuple[int, int], int] = {}

        def middle(a: int, b: int, mid: dict = mid) -> int:
            key = (min(a, b), max(a, b))
            if key not in mid:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                mid[key] = len(verts) - 1
            return mid[key]

        out = []
        for a, b, c in tris:
            ab, bc, ca = middle(a, b), middle(b, c), middle(c, a)
            out += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        tris = out
    return Mesh(np.array(verts), np.array(tris, dtype=np.int64))


def circumscribed_sphere_mesh(radius: float, subdivisions: int = 3) -> Mesh:
    """A closed polyhedron that contains the sphere of ``radius`` at the origin and touches it: a geodesic sphere
    scaled so that its nearest face plane lies at ``radius`` (3 subdivisions: 1280 triangles, its vertices at most
    0.46 % of the radius beyond the sphere)."""
    unit = _icosphere(subdivisions)
    a, b, c = (unit.vertices[unit.triangles[:, i]] for i in range(3))
    normal = np.cross(b - a, c - a)
    plane = np.einsum("ij,ij->i", a, normal / np.linalg.norm(normal, axis=1, keepdims=True))  # face distance
    return Mesh(unit.vertices * (radius / plane.min()), unit.triangles)


def circumscribed_cylinder_mesh(radius: float, half_length: float, segments: int = 48) -> Mesh:
    """A closed prism along z that contains the cylinder (``radius``, z in +-``half_length``) and touches it: a
    regular ``segments``-gon whose edges lie at ``radius`` (48: its corners 0.21 % of the radius beyond)."""
    phi = 2.0 * np.pi * (np.arange(segments) + 0.5) / segments
    rc = radius / np.cos(np.pi / segments)
    ring = np.column_stack([rc * np.cos(phi), rc * np.sin(phi)])
    verts = np.concatenate([np.column_stack([ring, np.full(segments, -half_length)]),
                            np.column_stack([ring, np.full(segments, half_length)]),
                            [[0.0, 0.0, -half_length], [0.0, 0.0, half_length]]])
    lo, hi, bottom, top = 0, segments, 2 * segments, 2 * segments + 1
    tris = []
    for i in range(segments):
        j = (i + 1) % segments
        tris += [(lo + i, lo + j, hi + j), (lo + i, hi + j, hi + i), (bottom, lo + j, lo + i), (top, hi + i, hi + j)]
    return Mesh(verts, np.array(tris, dtype=np.int64))


def primitive_meshes(arm: str, include_base: bool = False) -> dict[str, list[Mesh]]:
    """Per link, the plant's collision shapes (:func:`_primitive_parts`: for the FR3, panda_collision.urdf's spheres
    and cylinders; for the UR5, its MuJoCo geoms' convex hulls) as closed meshes that contain them, in the link
    frame (circumscribing polyhedra of the spheres and cylinders; the convex polyhedra themselves)."""
    model = ARMS[arm].model()
    out: dict[str, list[Mesh]] = {}
    for name, shapes in _primitive_parts(arm).items():
        if model.frames[model.getFrameId(name)].parentJoint == 0 and not include_base:
            continue
        for kind, rot, centre, size in shapes:
            if kind == "hull":  # a convex polyhedron (a mesh geom's hull, a box): exactly the shape
                mesh = size
            elif kind == "sphere":
                mesh = circumscribed_sphere_mesh(*size)
            else:
                mesh = circumscribed_cylinder_mesh(*size)
            mesh = Mesh(mesh.vertices @ rot.T + centre, mesh.triangles)
            _check_closed(mesh, f"{name} {kind}")
            out.setdefault(name, []).append(mesh)
    return out


def collision_parts(arm: str, include_base: bool = False, primitives: bool = False) -> dict[str, list[Mesh]]:
    """Per link frame name, the link's collision parts as closed meshes in the link's own frame.

    Only links that move with a joint (parent joint > 0) unless ``include_base``; links without collision
    geometry are absent. With ``primitives``, each link's parts also hold the model's primitive shapes
    (:func:`primitive_meshes`), so that a fit covers the union of the meshes and what the plant collides.
    """
    import coal
    import pinocchio as pin

    spec = ARMS.get(arm)
    if spec is None:
        raise ModelError(f"unknown arm {arm!r}: expected one of {sorted(ARMS)}")
    model = spec.model()
    urdf, package_dirs = spec.collision_urdf()
    gm = pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.COLLISION, package_dirs=package_dirs)
    parts: dict[str, list[Mesh]] = {}
    for g in gm.geometryObjects:
        frame = model.frames[g.parentFrame]
        if frame.parentJoint == 0 and not include_base:
            continue
        geo = g.geometry
        if isinstance(geo, coal.Box):
            mesh = _box_mesh(geo.halfSide)
        elif isinstance(geo, coal.BVHModelBase):
            verts = np.array(geo.vertices(), dtype=np.float64) * np.asarray(g.meshScale, dtype=np.float64)
            tris = np.array([[geo.tri_indices(i)[j] for j in range(3)] for i in range(geo.num_tris)])
            mesh = Mesh(verts, tris)
        else:
            raise ModelError(f"collision geometry {g.name!r} of link {frame.name!r} is a {type(geo).__name__}: "
                             "the fit handles meshes and boxes")
        # geometry -> parent joint (g.placement) -> link frame (inverse of the frame's placement in that joint)
        link_M_geom = frame.placement.inverse() * g.placement
        v = mesh.vertices @ np.asarray(link_M_geom.rotation).T + np.asarray(link_M_geom.translation)
        mesh = Mesh(v, mesh.triangles)
        _check_closed(mesh, g.name)
        parts.setdefault(frame.name, []).append(mesh)
    if primitives:
        for name, meshes in primitive_meshes(arm, include_base).items():
            parts.setdefault(name, []).extend(meshes)
    return parts


def _check_closed(mesh: Mesh, name: str) -> None:
    """Refuse a mesh that is not closed and consistently outward-oriented (the volume and inside tests need it)."""
    t = mesh.triangles
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    if len(np.unique(directed, axis=0)) != len(directed):
        raise ModelError(f"mesh {name!r} repeats a directed edge: not consistently oriented")
    undirected, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    if not np.all(counts == 2) or mesh_volume(mesh) <= 0.0:
        raise ModelError(f"mesh {name!r} is not closed and outward-oriented ({len(undirected)} edges)")


def mesh_volume(mesh: Mesh) -> float:
    """Volume [m^3] of a closed outward mesh (divergence theorem: sum of signed tetrahedra a . (b x c) / 6)."""
    a, b, c = (mesh.vertices[mesh.triangles[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def surface_points(mesh: Mesh, spacing_m: float, rng: np.random.Generator) -> np.ndarray:
    """The vertices, points along every edge at most ``spacing_m`` apart, and 2 / spacing^2 random points per unit
    area inside the triangles: what the spheres must cover."""
    t = mesh.triangles
    edges = np.unique(np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1), axis=0)
    out = [mesh.vertices]
    for i, j in edges:
        a, b = mesh.vertices[i], mesh.vertices[j]
        n = int(np.ceil(np.linalg.norm(b - a) / spacing_m))
        out.append(a + np.outer(np.arange(1, n) / n, b - a))
    a, b, c = (mesh.vertices[t[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    out.append(surface_random(mesh, int(np.ceil(2.0 * area / spacing_m**2)), rng))
    return np.concatenate(out)


def surface_random(mesh: Mesh, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniform on the mesh surface (area-weighted triangles, uniform barycentric coordinates)."""
    a, b, c = (mesh.vertices[mesh.triangles[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    idx = rng.choice(len(area), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    return (1 - s)[:, None] * a[idx] + (s * (1 - r2))[:, None] * b[idx] + (s * r2)[:, None] * c[idx]


def inside_mesh(mesh: Mesh, points: np.ndarray) -> np.ndarray:
    """Whether each point lies inside the closed mesh: a ray from the point along +z crosses its surface an odd
    number of times. Per triangle, only the points inside its x-y bounding box are tested (points sorted by x);
    a ray exactly through an edge or vertex (probability zero for random samples) may be miscounted."""
    order = np.argsort(points[:, 0])
    xs = points[order, 0]
    crossings = np.zeros(len(points), dtype=np.int64)
    for tri in mesh.vertices[mesh.triangles]:
        (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = tri
        det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if det == 0.0:
            continue  # parallel to the ray
        lo, hi = np.searchsorted(xs, [min(x0, x1, x2), max(x0, x1, x2)], side="left")
        idx = order[lo:hi]
        p = points[idx]
        idx = idx[(p[:, 1] >= min(y0, y1, y2)) & (p[:, 1] <= max(y0, y1, y2))]
        p = points[idx]
        # barycentric coordinates of the point's x-y in the triangle's projection
        u = ((p[:, 0] - x0) * (y2 - y0) - (x2 - x0) * (p[:, 1] - y0)) / det
        v = ((x1 - x0) * (p[:, 1] - y0) - (p[:, 0] - x0) * (y1 - y0)) / det
        hit = (u >= 0.0) & (v >= 0.0) & (u + v < 1.0)
        z = z0 + u * (z1 - z0) + v * (z2 - z0)
        hit &= z > p[:, 2]
        crossings[idx[hit]] += 1
    return crossings % 2 == 1


def inside_parts(parts: list[Mesh], points: np.ndarray) -> np.ndarray:
    inside = np.zeros(len(points), dtype=bool)
    for mesh in parts:
        lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
        cand = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1) & ~inside)
        inside[cand] = inside_mesh(mesh, points[cand])
    return inside


# --------------------------------------------------------------------------------------------------------- fit


def _dist(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points[:, None, :] - centres[None, :, :], axis=-1)


def _lloyd(points: np.ndarray, centres: np.ndarray, iters: int = 30) -> np.ndarray:
    centres = centres.copy()
    for _ in range(iters):
        near = np.argmin(_dist(points, centres), axis=1)
        for j in range(len(centres)):
            if np.any(near == j):
                centres[j] = points[near == j].mean(axis=0)
    return centres


def _kmeanspp(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    centres = [points[rng.integers(len(points))]]
    for _ in range(1, k):
        d2 = np.min(_dist(points, np.array(centres)), axis=1) ** 2
        centres.append(points[rng.choice(len(points), p=d2 / d2.sum())])
    return np.array(centres)


def _axis_seeds(points: np.ndarray, k: int) -> np.ndarray:
    """k centres on the principal axis of the points, at the quantiles (i + 1/2) / k of their projections."""
    mean = points.mean(axis=0)
    axis = np.linalg.svd(points - mean, full_matrices=False)[2][0]
    proj = (points - mean) @ axis
    return mean + np.outer(np.quantile(proj, (np.arange(k) + 0.5) / k), axis)


def cover(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Radii that cover every point: each point goes to the sphere it lies deepest in (or nearest to covering
    it), each radius becomes the farthest of its points; a sphere given no point gets -inf (dropped)."""
    dist = _dist(points, centres)
    owner = np.argmin(dist - radii[None, :], axis=1)  # a dropped sphere (-inf) owns nothing
    out = np.full(len(centres), -np.inf)
    np.maximum.at(out, owner, dist[np.arange(len(points)), owner])
    return out


def _exclusive(dist: np.ndarray, radii: np.ndarray, j: int) -> np.ndarray:
    """Points no sphere other than j covers (those j must cover)."""
    others = np.delete(dist - radii[None, :], j, axis=1)
    return np.all(others > 0.0, axis=1) if others.shape[1] else np.ones(len(dist), dtype=bool)


def shrink(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Each radius, largest first, down to the farthest point only it covers; a sphere left with none gets -inf.
    Every point covered before stays covered."""
    radii = radii.copy()
    dist = _dist(points, centres)
    for j in np.argsort(-radii):
        if not np.isfinite(radii[j]):
            continue
        own = _exclusive(dist, radii, j)
        radii[j] = dist[own, j].max() if np.any(own) else -np.inf
    return radii


class MonteCarlo(NamedTuple):
    """Fixed uniform samples in a box [lo, hi], with whether each lies inside the link's geometry."""

    samples: np.ndarray
    inside: np.ndarray
    sample_volume_m3: float  # the box's volume over the number of samples drawn
    lo: np.ndarray
    hi: np.ndarray

    def outside_only(self) -> MonteCarlo:
        """The samples outside the geometry, each still worth the same volume (all the excess volume needs)."""
        keep = ~self.inside
        return self._replace(samples=self.samples[keep], inside=self.inside[keep])

    def contains(self, centres: np.ndarray, radii: np.ndarray) -> bool:
        """Whether every sphere lies inside the box (outside it, volume would go uncounted)."""
        live = np.isfinite(radii)
        c, r = centres[live], radii[live, None]
        return bool(np.all(c - r >= self.lo) and np.all(c + r <= self.hi))

    def volumes(self, centres: np.ndarray, radii: np.ndarray) -> tuple[float, float, float]:
        """(union, excess, uncovered) [m^3]: inside the spheres; inside them and outside the geometry; inside the
        geometry and outside them."""
        live = np.isfinite(radii)
        d2 = np.sum((self.samples[:, None, :] - centres[None, live, :]) ** 2, axis=-1)
        in_union = np.any(d2 <= radii[None, live] ** 2, axis=1)
        return (np.count_nonzero(in_union) * self.sample_volume_m3,
                np.count_nonzero(in_union & ~self.inside) * self.sample_volume_m3,
                np.count_nonzero(self.inside & ~in_union) * self.sample_volume_m3)

    def excess(self, centres: np.ndarray, radii: np.ndarray) -> float:
        return self.volumes(centres, radii)[1]

    def excess_gradient(self, centres: np.ndarray, radii: np.ndarray, tau_m: float):
        """The excess volume [m^3] and the gradient of its smoothed form (each sphere's indicator a sigmoid of
        (r - d) / tau, the union's 1 - prod (1 - s_k)) with respect to the centres (k, 3) and the radii (k,)."""
        live = np.isfinite(radii)
        diff = self.samples[:, None, :] - centres[None, :, :]  # (n, k, 3)
        d = np.linalg.norm(diff, axis=-1)
        excess = np.count_nonzero(np.any(d <= radii[None, :], axis=1) & ~self.inside) * self.sample_volume_m3
        z = (np.where(live, radii, 0.0)[None, :] - d) / tau_m
        s = 1.0 / (1.0 + np.exp(-np.clip(z, -40.0, 40.0)))
        s[:, ~live] = 0.0
        free = 1.0 - s
        prefix = np.cumprod(np.concatenate([np.ones((len(s), 1)), free[:, :-1]], axis=1), axis=1)
        others_free = prefix * _suffix_products(free)  # product over the other spheres of (1 - s)
        g = (~self.inside)[:, None] * others_free * s * free * (self.sample_volume_m3 / tau_m)
        d_r = g.sum(axis=0)
        d_c = np.einsum("nk,nki->ki", g / np.maximum(d, 1e-12), diff)
        d_r[~live] = 0.0
        d_c[~live] = 0.0
        return excess, d_c, d_r


def _suffix_products(free: np.ndarray) -> np.ndarray:
    """Per column k, the product of the columns after k (1 for the last)."""
    out = np.ones_like(free)
    for j in range(free.shape[1] - 2, -1, -1):
        out[:, j] = out[:, j + 1] * free[:, j + 1]
    return out


def _box_of(centres: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    live = np.isfinite(radii)
    return (centres[live] - radii[live, None]).min(axis=0), (centres[live] + radii[live, None]).max(axis=0)


def _monte_carlo(parts: list[Mesh], lo: np.ndarray, hi: np.ndarray, n: int, rng: np.random.Generator,
                 pad_m: float = 0.0) -> MonteCarlo:
    lo, hi = lo - pad_m, hi + pad_m
    samples = lo + rng.random((n, 3)) * (hi - lo)
    return MonteCarlo(samples, inside_parts(parts, samples), float(np.prod(hi - lo)) / n, lo, hi)


def descend(points: np.ndarray, mc: MonteCarlo, centres: np.ndarray, steps: int, lr_m: float, tau_m: float):
    """Step 3: gradient descent (Adam) of the excess volume over the centres, the radii set by :func:`cover`
    after every step, so every point stays covered. d excess / d c_k counts the radius's change through the
    farthest point it covers: dr_k/dc_k = (c_k - p_far) / r_k. Returns the best (centres, radii, excess)."""
    radii = cover(points, centres, np.zeros(len(centres)))  # zeros: each point to its nearest centre
    best = (np.inf, centres.copy(), radii.copy())
    m, v = np.zeros_like(centres), np.zeros_like(centres)
    for t in range(1, steps + 2):
        value, d_c, d_r = mc.excess_gradient(centres, radii, tau_m)
        if value < best[0] and mc.contains(centres, radii):
            best = (value, centres.copy(), radii.copy())
        if t > steps:
            break
        dist = _dist(points, centres)
        owner = np.argmin(dist - radii[None, :], axis=1)
        for j in np.flatnonzero(np.isfinite(radii)):
            mine = np.flatnonzero(owner == j)
            if len(mine) == 0:
                continue
            far = points[mine[np.argmax(dist[mine, j])]]
            d_c[j] += d_r[j] * (centres[j] - far) / max(radii[j], 1e-12)
        m = 0.9 * m + 0.1 * d_c
        v = 0.999 * v + 0.001 * d_c**2
        step = lr_m * 0.5 * (1 + np.cos(np.pi * t / steps)) + 0.02 * lr_m
        centres = centres - step * (m / (1 - 0.9**t)) / (np.sqrt(v / (1 - 0.999**t)) + 1e-30)
        radii = cover(points, centres, radii)
    return best[1], best[2], best[0]


def _split_seed(points: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """The previous spheres' centres plus one: the largest sphere's points split in two along their principal
    axis (its centre replaced by the two halves' means)."""
    centres, radii = previous[:, :3], previous[:, 3]
    owner = np.argmin(_dist(points, centres) - radii[None, :], axis=1)
    j = int(np.argmax(radii))
    mine = points[owner == j]
    halves = _lloyd(mine, _axis_seeds(mine, 2), iters=10)
    return np.concatenate([np.delete(centres, j, axis=0), halves])


def fit_link(parts: list[Mesh], k: int, fit_points: np.ndarray, cover_points: np.ndarray,
             rng: np.random.Generator, restarts: int, mc_samples: int, steps: int,
             previous: np.ndarray | None = None) -> np.ndarray:
    """At most k spheres (n <= k, 4) [x, y, z, r] covering every point of ``cover_points``; ``previous`` (the fit
    with k - 1) is split for one more seed and is itself a candidate, so more spheres never fit worse."""
    seeds = [_axis_seeds(fit_points, k)] + [_kmeanspp(fit_points, k, rng) for _ in range(restarts)]
    if previous is not None:
        seeds.append(_split_seed(fit_points, previous))
    candidates = [] if previous is None else [(previous[:, :3], previous[:, 3])]
    boxes = []
    for seed in seeds:
        centres = _lloyd(fit_points, seed)
        radii = cover(fit_points, centres, np.zeros(len(centres)))
        scale = float(np.mean(radii[np.isfinite(radii)]))
        mc = _monte_carlo(parts, *_box_of(centres, radii), mc_samples, rng, pad_m=0.2 * scale).outside_only()
        c, r, _ = descend(fit_points, mc, centres, steps, lr_m=0.05 * scale, tau_m=0.02 * scale)
        live = np.isfinite(r)
        c, r = c[live], r[live]
        candidates.append((c, shrink(cover_points, c, cover(cover_points, c, r))))
        boxes.append(_box_of(*candidates[-1]))
    # compare every candidate on one set of samples around them all
    lo = np.min([b[0] for b in boxes] + [_box_of(*c)[0] for c in candidates], axis=0)
    hi = np.max([b[1] for b in boxes] + [_box_of(*c)[1] for c in candidates], axis=0)
    pad = 0.1 * max(float(np.max(r[np.isfinite(r)])) for _, r in candidates)  # room for prune() to grow spheres
    judge = _monte_carlo(parts, lo, hi, 2 * mc_samples, rng, pad_m=pad).outside_only()
    c, r = min((prune(cover_points, judge, *cr) for cr in candidates), key=lambda cr: judge.excess(*cr))
    live = np.isfinite(r)
    return np.column_stack([c[live], r[live]])


def prune(points: np.ndarray, mc: MonteCarlo, centres: np.ndarray, radii: np.ndarray, slack: float = 0.01):
    """Drop spheres while dropping one (the others growing to cover its points, then shrinking) adds at most
    ``slack`` (1 %) to the excess volume: a sphere that alone covers only a sliver is not worth its cost."""
    live = np.isfinite(radii)
    centres, radii = centres[live], radii[live]
    value = mc.excess(centres, radii)
    improved = True
    while improved and len(radii) > 1:
        improved = False
        for j in np.argsort(radii):
            c = np.delete(centres, j, axis=0)
            r = shrink(points, c, cover(points, c, np.delete(radii, j)))
            v = mc.excess(c, r) if mc.contains(c, r) else np.inf
            if v <= value * (1 + slack) and np.all(np.isfinite(r)):
                centres, radii, value, improved = c, r, v, True
                break
    return centres, radii


# ----------------------------------------------------------------------------------------------------- measure


def measure(parts: list[Mesh], spheres: np.ndarray, rng: np.random.Generator, mc_samples: int,
            surface_samples: int) -> dict:
    """The shipped coverage record of one link (fresh random samples from ``rng``)."""
    centres, radii = spheres[:, :3], spheres[:, 3]

    def outside(points):
        return np.min(_dist(points, centres) - radii[None, :], axis=1)

    verts = np.concatenate([m.vertices for m in parts])
    out_v = outside(verts)
    surf = np.concatenate([surface_random(m, surface_samples // len(parts), rng) for m in parts])
    out_s = outside(surf)
    if len(parts) == 1:
        mesh_vol, mesh_method = mesh_volume(parts[0]), "divergence theorem"
    else:  # overlapping parts: the volume of their union by Monte Carlo in their bounding box
        lo = np.min([m.vertices.min(axis=0) for m in parts], axis=0)
        hi = np.max([m.vertices.max(axis=0) for m in parts], axis=0)
        mc = _monte_carlo(parts, lo, hi, mc_samples, rng)
        mesh_vol = float(np.count_nonzero(mc.inside) * mc.sample_volume_m3)
        mesh_method = f"Monte Carlo, {mc_samples} uniform samples in the parts' bounding box"
    protrusion = _protrusion(parts, centres, radii, rng, 20000)
    mc = _monte_carlo(parts, *_box_of(centres, radii), mc_samples, rng)
    union, excess, uncovered = mc.volumes(centres, radii)
    box = mc.sample_volume_m3 * mc_samples
    p = np.array([union, excess, uncovered]) / box
    se = np.sqrt(p * (1 - p) / mc_samples) * box
    return {
        "vertices": int(len(verts)),
        "covered": int(np.count_nonzero(out_v <= 0.0)),
        "max_outside_m": float(max(0.0, out_v.max())),
        "mesh_volume_m3": mesh_vol,
        "spheres_volume_m3": union,
        "excess_volume_m3": excess,
        "uncovered_mesh_volume_m3": uncovered,
        "volume_std_error_m3": float(se.max()),
        "mesh_volume_method": mesh_method,
        "volume_method": f"Monte Carlo, {mc_samples} uniform samples in the spheres' bounding box",
        "surface_samples": int(len(surf)),
        "surface_covered": int(np.count_nonzero(out_s <= 0.0)),
        "surface_max_outside_m": float(max(0.0, out_s.max())),
        "max_protrusion_m": protrusion[0],
        "p95_protrusion_m": protrusion[1],
        "parts": len(parts),
    }


def measure_primitives(arm: str, name: str, spheres: np.ndarray, rng: np.random.Generator, per_shape: int) -> dict:
    """How well one link's spheres cover its primitive shapes (the exact spheres and cylinders, not the meshes the
    fit covered; a convex hull is exact as fitted): random points on each shape's surface, how many are covered and
    the farthest one outside [m]."""
    shapes = _primitive_parts(arm).get(name, [])
    if not shapes:
        return {"primitive_shapes": 0, "primitive_surface_samples": 0, "primitive_surface_covered": 0,
                "primitive_surface_max_outside_m": 0.0}
    surf = _primitive_surface(shapes, per_shape, rng)
    out = np.min(_dist(surf, spheres[:, :3]) - spheres[None, :, 3], axis=1)
    return {"primitive_shapes": len(shapes), "primitive_surface_samples": int(len(surf)),
            "primitive_surface_covered": int(np.count_nonzero(out <= 0.0)),
            "primitive_surface_max_outside_m": float(max(0.0, out.max()))}


def _protrusion(parts: list[Mesh], centres: np.ndarray, radii: np.ndarray, rng: np.random.Generator,
                n: int) -> tuple[float, float]:
    """How far the spheres reach beyond the geometry: over random points of the union's boundary that lie outside
    the geometry, the largest and the 95th-percentile distance [m] to its surface (coal, point to mesh)."""

    per = max(1, n // len(radii))
    u = rng.normal(size=(len(radii), per, 3))
    pts = (centres[:, None] + radii[:, None, None] * u / np.linalg.norm(u, axis=-1, keepdims=True)).reshape(-1, 3)
    owner = np.repeat(np.arange(len(radii)), per)
    d = _dist(pts, centres) - radii[None, :]
    d[np.arange(len(pts)), owner] = np.inf
    pts = pts[np.all(d > 0.0, axis=1)]  # on the union's boundary: inside no other sphere
    pts = pts[~inside_parts(parts, pts)]
    if len(pts) == 0:
        return 0.0, 0.0
    dist = _point_mesh_distance(parts, pts)
    return float(dist.max()), float(np.quantile(dist, 0.95))


def _primitive_parts(arm: str) -> dict[str, list[tuple[str, np.ndarray, np.ndarray, tuple[float, ...]]]]:
    """Per link, the shapes the arm's MuJoCo plant collides, as (kind, rotation, centre, size) in the link frame:
    ("sphere", R, c, (r,)), ("cylinder", R, c, (r, half_length)) along R's z, or ("hull", R, c, mesh), a closed
    convex polyhedron (a Mesh in the shape's frame). For the FR3 (ArmSpec.plant None) the primitive shapes of its
    own URDF, panda_collision.urdf (what its MuJoCo plant is built from and shared.self_collision checks); for an
    arm with a plant model, that model's collision geoms (:func:`_plant_geoms`)."""
    import coal
    import pinocchio as pin

    if ARMS[arm].plant is not None:
        return _plant_geoms(arm)
    model = ARMS[arm].model()
    from shared.robot_model import RobotModel

    gm = pin.buildGeomFromUrdfString(model, RobotModel().urdf, pin.GeometryType.COLLISION)
    out: dict[str, list] = {}
    for g in gm.geometryObjects:
        frame = model.frames[g.parentFrame]
        m = frame.placement.inverse() * g.placement
        geo = g.geometry
        if isinstance(geo, coal.Sphere):
            shape = ("sphere", np.asarray(m.rotation), np.asarray(m.translation), (geo.radius,))
        elif isinstance(geo, coal.Cylinder):
            shape = ("cylinder", np.asarray(m.rotation), np.asarray(m.translation), (geo.radius, geo.halfLength))
        else:
            raise ModelError(f"primitive {g.name!r} is a {type(geo).__name__}: expected spheres and cylinders")
        out.setdefault(frame.name, []).append(shape)
    return out


def convex_hull_mesh(graph: np.ndarray, vertices: np.ndarray) -> Mesh:
    """The convex hull MuJoCo collides for a mesh geom, from its compiled ``mesh_graph`` block (numvert, numface,
    vert_edgeadr[numvert], vert_globalid[numvert], edge_localid[numvert + 3 numface], face_globalid[3 numface];
    face vertex ids index the mesh's own ``vertices``), its unused vertices dropped and every face turned outward
    (the normal away from the vertices' mean, inside a convex polyhedron)."""
    nv, nf = int(graph[0]), int(graph[1])
    faces = np.asarray(graph[2 + 3 * nv + 3 * nf: 2 + 3 * nv + 6 * nf], dtype=np.int64).reshape(nf, 3)
    used, tris = np.unique(faces, return_inverse=True)
    verts = np.asarray(vertices, dtype=np.float64)[used]
    tris = tris.reshape(nf, 3)
    a, b, c = (verts[tris[:, i]] for i in range(3))
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a - verts.mean(axis=0)) > 0.0
    tris[~outward] = tris[~outward][:, [0, 2, 1]]
    return Mesh(verts, tris)


def _plant_geoms(arm: str) -> dict[str, list[tuple[str, np.ndarray, np.ndarray, object]]]:
    """Per link, the colliding geoms of the arm's compiled MuJoCo plant (ArmSpec.plant) in the link frame (MuJoCo's
    body frame of the same name: the URDF link frame): a mesh as the convex hull MuJoCo collides
    (:func:`convex_hull_mesh`), a box as its polyhedron, spheres and cylinders as such. Geoms that collide with
    nothing (contype and conaffinity 0) are left out."""
    import mujoco

    m = ARMS[arm].plant()
    out: dict[str, list] = {}
    for g in range(m.ngeom):
        if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
            continue
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g]))
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, m.geom_quat[g])
        rot, centre, size, kind = rot.reshape(3, 3), np.array(m.geom_pos[g], dtype=np.float64), m.geom_size[g], \
            m.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_MESH:
            mesh_id = int(m.geom_dataid[g])
            adr, n = int(m.mesh_vertadr[mesh_id]), int(m.mesh_vertnum[mesh_id])
            shape = ("hull", rot, centre, convex_hull_mesh(m.mesh_graph[m.mesh_graphadr[mesh_id]:],
                                                           m.mesh_vert[adr:adr + n]))
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            shape = ("hull", rot, centre, _box_mesh(np.array(size, dtype=np.float64)))
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            shape = ("sphere", rot, centre, (float(size[0]),))
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            shape = ("cylinder", rot, centre, (float(size[0]), float(size[1])))
        else:
            raise ModelError(f"geom {g} of body {body!r} of the {arm} plant has MuJoCo type {int(kind)}: the fit "
                             "handles meshes, boxes, spheres and cylinders")
        out.setdefault(body, []).append(shape)
    return out


def _hull_planes(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals (m, 3) and offsets (m,) of a convex mesh's faces: inside where n . x <= b for all."""
    a, b, c = (mesh.vertices[mesh.triangles[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n, np.einsum("ij,ij->i", n, a)


def _shape_bounds(kind: str, rot: np.ndarray, centre: np.ndarray, size) -> tuple[np.ndarray, np.ndarray]:
    """A box (lo, hi) in the link frame that holds the shape."""
    if kind == "hull":
        v = size.vertices @ rot.T + centre
        return v.min(axis=0), v.max(axis=0)
    return centre - max(size), centre + max(size)


def _primitive_distance(shapes, points: np.ndarray) -> np.ndarray:
    """Signed distance [m] of each point to the union of the primitives (> 0 outside). For a convex hull, the
    largest distance beyond its face planes: exact inside (minus the depth to the nearest face) and on it, a lower
    bound outside (exact where the nearest point lies inside a face)."""
    best = np.full(len(points), np.inf)
    for kind, rot, c, size in shapes:
        p = (points - c) @ rot  # in the shape's frame
        if kind == "hull":
            normal, offset = _hull_planes(size)
            d = np.max(p @ normal.T - offset[None, :], axis=1)
        elif kind == "sphere":
            d = np.linalg.norm(p, axis=1) - size[0]
        else:
            q = np.column_stack([np.linalg.norm(p[:, :2], axis=1) - size[0], np.abs(p[:, 2]) - size[1]])
            d = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
        best = np.minimum(best, d)
    return best


def _primitive_surface(shapes, n: int, rng: np.random.Generator) -> np.ndarray:
    """About n random points on the primitives' surfaces, in the link frame (those inside another primitive too)."""
    pts = []
    for kind, rot, c, size in shapes:
        if kind == "hull":
            p = surface_random(size, n, rng)
        elif kind == "sphere":
            u = rng.normal(size=(n, 3))
            p = size[0] * u / np.linalg.norm(u, axis=1, keepdims=True)
        else:
            r, h = size
            phi, z = rng.random(n) * 2 * np.pi, (rng.random(n) * 2 - 1) * h
            side = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
            rho, phi2 = r * np.sqrt(rng.random(n)), rng.random(n) * 2 * np.pi
            cap = np.column_stack([rho * np.cos(phi2), rho * np.sin(phi2), np.where(rng.random(n) < 0.5, -h, h)])
            p = np.concatenate([side, cap])
        pts.append(p @ rot.T + c)
    return np.concatenate(pts)


def _point_mesh_distance(parts: list[Mesh], points: np.ndarray) -> np.ndarray:
    """Unsigned distance [m] of each point to the nearest surface of ``parts`` (coal, point against mesh)."""
    import coal

    probe, request, result = coal.Sphere(1e-9), coal.DistanceRequest(), coal.DistanceResult()
    dist = np.full(len(points), np.inf)
    for mesh in parts:
        bvh = coal.BVHModelOBBRSS()
        bvh.beginModel(len(mesh.triangles), len(mesh.vertices))
        bvh.addVertices(mesh.vertices)
        bvh.addTriangles(mesh.triangles.astype(np.int64))
        bvh.endModel()
        fn, origin = coal.ComputeDistance(bvh, probe), coal.Transform3s()
        for i, p in enumerate(points):
            result.clear()
            dist[i] = min(dist[i], fn(origin, coal.Transform3s(np.eye(3), p), request, result) + 1e-9)
    return dist


def compare_primitives(arm: str, spheres: dict[str, np.ndarray], configurations: int, seed: int) -> dict:
    """The whole arm in the world at ``configurations`` random q within the limits: how far the mesh vertices
    (links with spheres) reach outside the model's primitive shapes (all links), how far those primitives' surfaces
    reach beyond the spheres (and the base link's mesh, which has no spheres), and the volumes."""
    import pinocchio as pin

    model = ARMS[arm].model()
    data = model.createData()
    parts = collision_parts(arm, include_base=True)
    prims = _primitive_parts(arm)
    base = [name for name in parts if model.frames[model.getFrameId(name)].parentJoint == 0]
    rng = np.random.default_rng(seed)
    local_surf = {name: _primitive_surface(shapes, 4000, rng) for name, shapes in prims.items()}
    mesh_out, prim_beyond, prim_p99 = [], [], []
    by_link: dict[str, float] = {}  # the farthest any point of a link's primitives lies beyond, over all q
    for _ in range(configurations):
        q = model.lowerPositionLimit + rng.random(model.nq) * (model.upperPositionLimit - model.lowerPositionLimit)
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)

        def world(name, p):
            m = data.oMf[model.getFrameId(name)]
            return p @ np.asarray(m.rotation).T + np.asarray(m.translation)

        shapes = [(k, np.asarray(data.oMf[model.getFrameId(n)].rotation) @ rot, world(n, c[None])[0], size)
                  for n, sh in prims.items() for k, rot, c, size in sh]
        verts = np.concatenate([world(n, m.vertices) for n in spheres for m in parts[n]])
        mesh_out.append(max(0.0, float(_primitive_distance(shapes, verts).max())))
        surf = np.concatenate([world(n, p) for n, p in local_surf.items()])
        owner = np.concatenate([[n] * len(p) for n, p in local_surf.items()])
        keep = (_primitive_distance(shapes, surf) > -1e-12) & (surf[:, 2] >= 0.0)
        # on the primitives' union boundary, above the floor the base stands on (link1's lowest sphere dips below)
        surf, owner = surf[keep], owner[keep]
        sp = np.concatenate([np.column_stack([world(n, s[:, :3]), s[:, 3]]) for n, s in spheres.items()])
        beyond = np.min(_dist(surf, sp[:, :3]) - sp[None, :, 3], axis=1)
        base_parts = [Mesh(world(n, m.vertices), m.triangles) for n in base for m in parts[n]]
        out = beyond > 0.0
        if base_parts and np.any(out):
            in_base = inside_parts(base_parts, surf[out])
            d_base = np.where(in_base, 0.0, _point_mesh_distance(base_parts, surf[out]))
            beyond[out] = np.minimum(beyond[out], d_base)
        prim_beyond.append(max(0.0, float(beyond.max())))
        for n in local_surf:
            mine = beyond[owner == n]
            by_link[n] = max(by_link.get(n, 0.0), float(mine.max()) if len(mine) else 0.0, 0.0)
        prim_p99.append(max(0.0, float(np.quantile(beyond, 0.99))))
    vol = {}
    for n, sh in prims.items():
        lo = np.min([_shape_bounds(*shape)[0] for shape in sh], axis=0) - 0.1
        hi = np.max([_shape_bounds(*shape)[1] for shape in sh], axis=0) + 0.1
        x = lo + rng.random((400000, 3)) * (hi - lo)
        vol[n] = float(np.mean(_primitive_distance(sh, x) <= 0.0) * np.prod(hi - lo))
    return {"configurations": configurations, "mesh_outside_primitives_max_m": max(mesh_out),
            "primitives_beyond_spheres_max_m": max(prim_beyond),
            "primitives_beyond_spheres_median_m": float(np.median(prim_beyond)),
            "primitives_beyond_spheres_p99_max_m": max(prim_p99), "primitives_volume_m3": vol,
            "primitives_beyond_spheres_by_link_max_m": by_link}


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
    parts = collision_parts(args.arm, args.include_base, primitives=args.cover_primitives)
    links = args.links if args.links is not None else list(parts)
    unknown = [name for name in links if name not in parts]
    if unknown:
        ap.error(f"--links {unknown}: expected links with collision geometry, among {list(parts)}")
    flags = argv if argv is not None else sys.argv[1:]
    result = {
        "arm": args.arm,
        "generated_by": " ".join(["scripts/fit_link_spheres.py"] + [shlex.quote(f) for f in flags]),
        "frame_convention": FRAME_CONVENTION,
        "links": {},
        "coverage": {},
    }
    t0 = time.perf_counter()
    for name in links:
        t_link = time.perf_counter()
        # one generator per link, so fitting one link alone reproduces its spheres in the full file
        rng = np.random.default_rng([args.seed, zlib.crc32(name.encode())])
        fit_points = np.concatenate([surface_points(m, args.fit_spacing_mm * 1e-3, rng) for m in parts[name]])
        cover_points = np.concatenate([surface_points(m, args.spacing_mm * 1e-3, rng) for m in parts[name]])
        fits, excess = [], []
        for k in range(1, args.max_spheres + 1):
            spheres = fit_link(parts[name], k, fit_points, cover_points, rng, args.restarts, args.mc_samples,
                               args.steps, fits[-1] if fits else None)
            fits.append(spheres)
            check = _monte_carlo(parts[name], *_box_of(spheres[:, :3], spheres[:, 3]), args.mc_samples,
                                 np.random.default_rng([args.seed + 2, k]))
            excess.append(check.excess(spheres[:, :3], spheres[:, 3]))
        best = min(excess)
        chosen = next(i for i, e in enumerate(excess) if e - best <= max(args.tolerance * best, args.min_gain_m3))
        spheres = fits[chosen]
        cov = measure(parts[name], spheres, np.random.default_rng([args.seed + 1, zlib.crc32(name.encode())]),
                      args.measure_samples, 100000)
        cov["cover_points"] = int(len(cover_points))
        cov["excess_by_max_spheres_m3"] = excess
        if args.cover_primitives:
            cov.update(measure_primitives(args.arm, name, spheres,
                                          np.random.default_rng([args.seed + 3, zlib.crc32(name.encode())]), 40000))
        result["links"][name] = [[float(x) for x in s] for s in spheres]
        result["coverage"][name] = cov
        print(f"{name}: {len(spheres)} spheres, {cov['covered']}/{cov['vertices']} vertices covered, "
              f"surface max outside {cov['surface_max_outside_m'] * 1e3:.4f} mm, mesh {cov['mesh_volume_m3']:.6f} "
              f"spheres {cov['spheres_volume_m3']:.6f} excess {cov['excess_volume_m3']:.6f} m^3 "
              f"(by k: {' '.join(f'{e:.6f}' for e in excess)})"
              + (f", primitives' surface max outside {cov['primitive_surface_max_outside_m'] * 1e3:.4f} mm"
                 if args.cover_primitives else "") + f", {time.perf_counter() - t_link:.1f} s", flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out} ({sum(len(s) for s in result['links'].values())} spheres, "
          f"{time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
