"""What the shipped spheres are measured by: vertices and surface points covered, volumes (mesh, union, excess,
uncovered), protrusion past the mesh, and the comparison with the plant's primitive collision shapes.
"""

from __future__ import annotations

import numpy as np

from shared.arms.base import frame_index

from .meshes import (Mesh, arm_spec, collision_parts, hull_planes, inside_parts, mesh_volume, primitive_parts,
                     surface_random)
from .fit import box_of, distances, monte_carlo


def measure(parts: list[Mesh], spheres: np.ndarray, rng: np.random.Generator, mc_samples: int,
            surface_samples: int, protrusion_samples: int = 20000) -> dict:
    """The shipped coverage record of one link (fresh random samples from ``rng``)."""
    centres, radii = spheres[:, :3], spheres[:, 3]

    def outside(points):
        return np.min(distances(points, centres) - radii[None, :], axis=1)

    verts = np.concatenate([m.vertices for m in parts])
    out_v = outside(verts)
    surf = np.concatenate([surface_random(m, surface_samples // len(parts), rng) for m in parts])
    out_s = outside(surf)
    if len(parts) == 1:
        mesh_vol, mesh_method = mesh_volume(parts[0]), "divergence theorem"
    else:  # overlapping parts: the volume of their union by Monte Carlo in their bounding box
        lo = np.min([m.vertices.min(axis=0) for m in parts], axis=0)
        hi = np.max([m.vertices.max(axis=0) for m in parts], axis=0)
        mc = monte_carlo(parts, lo, hi, mc_samples, rng)
        mesh_vol = float(np.count_nonzero(mc.inside) * mc.sample_volume_m3)
        mesh_method = f"Monte Carlo, {mc_samples} uniform samples in the parts' bounding box"
    protrusion = _protrusion(parts, centres, radii, rng, protrusion_samples)
    mc = monte_carlo(parts, *box_of(centres, radii), mc_samples, rng)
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
    shapes = primitive_parts(arm).get(name, [])
    if not shapes:
        return {"primitive_shapes": 0, "primitive_surface_samples": 0, "primitive_surface_covered": 0,
                "primitive_surface_max_outside_m": 0.0}
    surf = _primitive_surface(shapes, per_shape, rng)
    out = np.min(distances(surf, spheres[:, :3]) - spheres[None, :, 3], axis=1)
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
    d = distances(pts, centres) - radii[None, :]
    d[np.arange(len(pts)), owner] = np.inf
    pts = pts[np.all(d > 0.0, axis=1)]  # on the union's boundary: inside no other sphere
    pts = pts[~inside_parts(parts, pts)]
    if len(pts) == 0:
        return 0.0, 0.0
    dist = point_mesh_distance(parts, pts)
    return float(dist.max()), float(np.quantile(dist, 0.95))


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
            normal, offset = hull_planes(size)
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


def point_mesh_distance(parts: list[Mesh], points: np.ndarray) -> np.ndarray:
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

    model = arm_spec(arm).model()
    data = model.createData()
    parts = collision_parts(arm, include_base=True)
    prims = primitive_parts(arm)
    base = [name for name in parts if model.frames[frame_index(model, name)].parentJoint == 0]
    rng = np.random.default_rng(seed)
    local_surf = {name: _primitive_surface(shapes, 4000, rng) for name, shapes in prims.items()}
    mesh_out, prim_beyond, prim_p99 = [], [], []
    by_link: dict[str, float] = {}  # the farthest any point of a link's primitives lies beyond, over all q
    for _ in range(configurations):
        q = model.lowerPositionLimit + rng.random(model.nq) * (model.upperPositionLimit - model.lowerPositionLimit)
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)

        def world(name, p):
            m = data.oMf[frame_index(model, name)]
            return p @ np.asarray(m.rotation).T + np.asarray(m.translation)

        shapes = [(k, np.asarray(data.oMf[frame_index(model, n)].rotation) @ rot, world(n, c[None])[0], size)
                  for n, sh in prims.items() for k, rot, c, size in sh]
        verts = np.concatenate([world(n, m.vertices) for n in spheres for m in parts[n]])
        mesh_out.append(max(0.0, float(_primitive_distance(shapes, verts).max())))
        surf = np.concatenate([world(n, p) for n, p in local_surf.items()])
        owner = np.concatenate([[n] * len(p) for n, p in local_surf.items()])
        keep = (_primitive_distance(shapes, surf) > -1e-12) & (surf[:, 2] >= 0.0)
        # on the primitives' union boundary, above the floor the base stands on (link1's lowest sphere dips below)
        surf, owner = surf[keep], owner[keep]
        sp = np.concatenate([np.column_stack([world(n, s[:, :3]), s[:, 3]]) for n, s in spheres.items()])
        beyond = np.min(distances(surf, sp[:, :3]) - sp[None, :, 3], axis=1)
        base_parts = [Mesh(world(n, m.vertices), m.triangles) for n in base for m in parts[n]]
        out = beyond > 0.0
        if base_parts and np.any(out):
            in_base = inside_parts(base_parts, surf[out])
            d_base = np.where(in_base, 0.0, point_mesh_distance(base_parts, surf[out]))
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
