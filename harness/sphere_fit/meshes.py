"""The arm's collision geometry as closed, outward-oriented triangle meshes in each link's own frame: the URDF's
collision meshes, boxes, spheres and cylinders (Pinocchio / coal; a mesh that is not closed replaced by its convex
hull, what MuJoCo collides of it), the plant's primitive shapes as circumscribing polyhedra or convex hulls
(MuJoCo), and the mesh operations the fit needs (volume, surface points, inside tests).

``arm`` below is a name of :data:`shared.link_spheres.ARMS` or an :class:`shared.link_spheres.ArmSpec` (an arm
file's before it names spheres: :func:`shared.link_spheres.arm_file_spec`).

The geometry the fit covers, step 1 of :mod:`harness.sphere_fit`; see docs/link_spheres.md.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from shared.arms.base import frame_index
from shared.errors import ModelError
from shared.link_spheres import ARMS, ArmSpec


def arm_spec(arm: str | ArmSpec) -> ArmSpec:
    """The fit's view of ``arm``: an ArmSpec as it is, or the registered arm of that name."""
    if isinstance(arm, ArmSpec):
        return arm
    spec = ARMS.get(arm)
    if spec is None:
        raise ModelError(f"unknown arm {arm!r}: expected one of {sorted(ARMS)}")
    return spec


def arm_label(arm: str | ArmSpec) -> str:
    return arm.name if isinstance(arm, ArmSpec) else arm


class Mesh(NamedTuple):
    """A closed triangle mesh, outward-oriented: vertices (n, 3) [m], triangles (m, 3) vertex indices."""

    vertices: np.ndarray
    triangles: np.ndarray


def box_mesh(half: np.ndarray) -> Mesh:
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


def primitive_meshes(arm: str | ArmSpec, include_base: bool = False) -> dict[str, list[Mesh]]:
    """Per link, the plant's collision shapes (:func:`primitive_parts`: for the FR3, panda_collision.urdf's spheres
    and cylinders; for the UR5, its MuJoCo geoms' convex hulls) as closed meshes that contain them, in the link
    frame (circumscribing polyhedra of the spheres and cylinders; the convex polyhedra themselves)."""
    model = arm_spec(arm).model()
    out: dict[str, list[Mesh]] = {}
    for name, shapes in primitive_parts(arm).items():
        if model.frames[frame_index(model, name)].parentJoint == 0 and not include_base:
            continue
        for kind, rot, centre, size in shapes:
            if kind == "hull":  # a convex polyhedron (a mesh geom's hull, a box): exactly the shape
                mesh = size
                try:
                    check_closed(mesh, f"{name} {kind}")
                except ModelError:  # MuJoCo's hull graph with a sliver face or two: the hull of its vertices again
                    mesh = convex_hull_of(mesh.vertices)
            elif kind == "sphere":
                mesh = circumscribed_sphere_mesh(*size)
            else:
                mesh = circumscribed_cylinder_mesh(*size)
            mesh = Mesh(mesh.vertices @ rot.T + centre, mesh.triangles)
            check_closed(mesh, f"{name} {kind}")
            out.setdefault(name, []).append(mesh)
    return out


def collision_parts(arm: str | ArmSpec, include_base: bool = False, primitives: bool = False,
                    hulls: list[str] | None = None) -> dict[str, list[Mesh]]:
    """Per link frame name, the link's collision parts as closed meshes in the link's own frame.

    Only links that move with a joint (parent joint > 0) unless ``include_base``; links without collision
    geometry are absent. A mesh that is not closed and outward-oriented (an open or inconsistently wound mesh: no
    volume, no inside) is replaced by its convex hull (qhull through coal), which is what MuJoCo collides of any
    mesh and what shared.self_collision labels with; the names of the geometries so replaced are appended to
    ``hulls`` when given. A sphere or a cylinder becomes the closed polyhedron that contains it and touches it.
    With ``primitives``, each link's parts also hold the model's primitive shapes (:func:`primitive_meshes`), so
    that a fit covers the union of the meshes and what the plant collides.
    """
    import coal
    import pinocchio as pin

    spec = arm_spec(arm)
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
            mesh = box_mesh(geo.halfSide)
        elif isinstance(geo, coal.Sphere):
            mesh = circumscribed_sphere_mesh(geo.radius)
        elif isinstance(geo, coal.Cylinder):
            mesh = circumscribed_cylinder_mesh(geo.radius, geo.halfLength)
        elif isinstance(geo, coal.BVHModelBase):
            verts = np.array(geo.vertices(), dtype=np.float64) * np.asarray(g.meshScale, dtype=np.float64)
            tris = np.array([[geo.tri_indices(i)[j] for j in range(3)] for i in range(geo.num_tris)])
            mesh = Mesh(verts, tris)
            try:
                check_closed(mesh, g.name)
            except ModelError:
                mesh = convex_hull_of(verts)
                if hulls is not None:
                    hulls.append(g.name)
        else:
            raise ModelError(f"collision geometry {g.name!r} of link {frame.name!r} is a {type(geo).__name__}: "
                             "the fit handles meshes, boxes, spheres and cylinders")
        # geometry -> parent joint (g.placement) -> link frame (inverse of the frame's placement in that joint)
        link_M_geom = frame.placement.inverse() * g.placement
        v = mesh.vertices @ np.asarray(link_M_geom.rotation).T + np.asarray(link_M_geom.translation)
        mesh = Mesh(v, mesh.triangles)
        check_closed(mesh, g.name)
        parts.setdefault(frame.name, []).append(mesh)
    if primitives:
        for name, meshes in primitive_meshes(arm, include_base).items():
            parts.setdefault(name, []).extend(meshes)
    return parts


def convex_hull_of(points: np.ndarray) -> Mesh:
    """The convex hull of ``points`` (n, 3) as a closed mesh, every face turned outward (qhull through coal, its
    facets triangulated); ModelError when the points span no volume."""
    import coal

    points = np.asarray(points, dtype=np.float64)
    if len(points) < 4 or np.linalg.matrix_rank(points[1:] - points[0], tol=1e-9) < 3:
        raise ModelError(f"the convex hull of {len(points)} points that span no volume")
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(0, len(points))
    bvh.addVertices(points)
    bvh.endModel()
    bvh.buildConvexHull(True, "Qt")
    hull = bvh.convex
    verts = np.array(hull.points(), dtype=np.float64)
    tris = np.array([[t[i] for i in range(3)] for t in (hull.polygons(j) for j in range(hull.num_polygons))],
                    dtype=np.int64)
    used, tris = np.unique(tris, return_inverse=True)
    verts, tris = verts[used], tris.reshape(-1, 3)
    a, b, c = (verts[tris[:, i]] for i in range(3))
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a - verts.mean(axis=0)) > 0.0
    tris[~outward] = tris[~outward][:, [0, 2, 1]]
    return Mesh(verts, tris)


def check_closed(mesh: Mesh, name: str) -> None:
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


_CONVEX: dict[tuple[int, int], tuple[Mesh, tuple[np.ndarray, np.ndarray] | None]] = {}


def convex_planes(mesh: Mesh, tol: float = 1e-4) -> tuple[np.ndarray, np.ndarray] | None:
    """The face planes of a closed outward mesh that is convex, or None. Sliver faces (twice their area under
    1e-7 of the squared bounding-box diagonal, whose normals are noise) are left out; the mesh counts as convex when
    every vertex lies within ``tol`` of the diagonal behind every other face plane (a convex hull of float32
    vertices, as MuJoCo builds them, is convex to about 1e-5 m), so the planes misjudge at most points that close
    to the surface. Kept per mesh object (the fit asks about the same meshes many times)."""
    key = (id(mesh.vertices), id(mesh.triangles))
    hit = _CONVEX.get(key)
    if hit is not None and hit[0] is mesh:
        return hit[1]
    a, b, c = (mesh.vertices[mesh.triangles[:, i]] for i in range(3))
    diag2 = float(np.sum((mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0)) ** 2))
    faces = mesh.triangles[np.linalg.norm(np.cross(b - a, c - a), axis=1) > 1e-7 * diag2]
    planes = None
    if len(faces) >= 4:
        normal, offset = hull_planes(Mesh(mesh.vertices, faces))
        if all(np.all(chunk @ normal.T - offset[None, :] <= tol * diag2 ** 0.5)
               for chunk in np.array_split(mesh.vertices, max(1, len(mesh.vertices) // 500))):
            planes = (normal, offset)
    if len(_CONVEX) > 512:
        _CONVEX.clear()
    _CONVEX[key] = (mesh, planes)
    return planes


def inside_convex(planes: tuple[np.ndarray, np.ndarray], points: np.ndarray) -> np.ndarray:
    """Whether each point lies inside the convex polyhedron of ``planes`` (behind every face plane)."""
    normal, offset = planes
    out = np.zeros(len(points), dtype=bool)
    step = max(1, 4_000_000 // max(1, len(offset)))
    for i in range(0, len(points), step):
        out[i:i + step] = np.all(points[i:i + step] @ normal.T <= offset[None, :], axis=1)
    return out


def inside_parts(parts: list[Mesh], points: np.ndarray) -> np.ndarray:
    """Whether each point lies inside some part: a convex part by its face planes, any other by ray parity
    (:func:`inside_mesh`); the two agree off the surface."""
    inside = np.zeros(len(points), dtype=bool)
    for mesh in parts:
        lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
        cand = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1) & ~inside)
        planes = convex_planes(mesh)
        inside[cand] = inside_mesh(mesh, points[cand]) if planes is None else inside_convex(planes, points[cand])
    return inside


def primitive_parts(arm: str | ArmSpec) -> dict[str, list[tuple[str, np.ndarray, np.ndarray, tuple[float, ...]]]]:
    """Per link, the shapes the arm's MuJoCo plant collides, as (kind, rotation, centre, size) in the link frame:
    ("sphere", R, c, (r,)), ("cylinder", R, c, (r, half_length)) along R's z, or ("hull", R, c, mesh), a closed
    convex polyhedron (a Mesh in the shape's frame). For the FR3 (ArmSpec.plant None) the primitive shapes of its
    own URDF, panda_collision.urdf (what its MuJoCo plant is built from and shared.self_collision checks); for an
    arm with a plant model, that model's collision geoms (:func:`_plant_geoms`)."""
    import coal
    import pinocchio as pin

    if arm_spec(arm).plant is not None:
        return _plant_geoms(arm)
    model = arm_spec(arm).model()
    from shared.arms.fr3 import FR3

    gm = pin.buildGeomFromUrdfString(model, FR3().urdf, pin.GeometryType.COLLISION)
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


def _plant_geoms(arm: str | ArmSpec) -> dict[str, list[tuple[str, np.ndarray, np.ndarray, object]]]:
    """Per link, the colliding geoms of the arm's compiled MuJoCo plant (ArmSpec.plant) in the link frame (MuJoCo's
    body frame of the same name: the URDF link frame): a mesh as the convex hull MuJoCo collides
    (:func:`convex_hull_mesh`), a box as its polyhedron, spheres and cylinders as such. Geoms that collide with
    nothing (contype and conaffinity 0) are left out."""
    import mujoco

    m = arm_spec(arm).plant()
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
            shape = ("hull", rot, centre, box_mesh(np.array(size, dtype=np.float64)))
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            shape = ("sphere", rot, centre, (float(size[0]),))
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            shape = ("cylinder", rot, centre, (float(size[0]), float(size[1])))
        else:
            raise ModelError(f"geom {g} of body {body!r} of the {arm_label(arm)} plant has MuJoCo type {int(kind)}: "
                             "the fit handles meshes, boxes, spheres and cylinders")
        out.setdefault(body, []).append(shape)
    return out


def hull_planes(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals (m, 3) and offsets (m,) of a convex mesh's faces: inside where n . x <= b for all."""
    a, b, c = (mesh.vertices[mesh.triangles[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n, np.einsum("ij,ij->i", n, a)
