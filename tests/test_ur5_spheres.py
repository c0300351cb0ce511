"""The UR5's link spheres (issue 15 for the second arm): shared/data/ur5_link_spheres.json (the collision meshes of
ur5_robot.urdf) and ur5_link_spheres_plant.json (also the convex hulls the MuJoCo plant collides), their coverage
recomputed here from the meshes and from the compiled plant, placed in the world by Pinocchio's geometry placements
and by MuJoCo, independently of the fit script and of the link frames the spheres use; the kernels' sphere
positions against the NumPy twin and Pinocchio."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import warp as wp

from harness import sphere_fit as fit
from shared.config import load_config
from shared.link_spheres import ARMS, joint_frame_spheres, load_link_spheres, plant_spheres_path, spheres_path
from shared.arms.ur5 import UR5, ur5_urdf
from solver_side import reference as ref
from solver_side.kernels import kernel_set
from solver_side.arm_inputs import arm_spheres
from tests.conftest import PRECISIONS
from tests.test_collision_cost import _empty_world
from tests.test_link_spheres import SURFACE_TOL_M, TOL_M, _outside, _per_link, _random_q, _world_points

MOVING_LINKS = {"shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link",
                "ee_link"}


@pytest.fixture(scope="module")
def model():
    return UR5().pinocchio_model()


@pytest.fixture(scope="module")
def geometry(model):
    """ur5_robot.urdf's collision geometry on the UR5 model, read here from shared.arms.ur5's URDF text (its meshes
    named by their installed paths), not through the fit script's ArmSpec."""
    import pinocchio as pin

    return pin.buildGeomFromUrdfString(model, ur5_urdf(), pin.GeometryType.COLLISION)


@pytest.fixture(scope="module")
def mesh_spheres(model):
    return load_link_spheres("ur5", model=model)


@pytest.fixture(scope="module")
def plant_spheres(model):
    return load_link_spheres("ur5", path=plant_spheres_path("ur5"), model=model)


def hull_faces(m, mesh_id: int) -> np.ndarray:
    """(F, 3, 3) the triangles of the convex hull MuJoCo collides for mesh ``mesh_id``, in the mesh's frame, read from
    the compiled ``mesh_graph`` (numvert, numface, vert_edgeadr, vert_globalid, edge_localid, face_globalid)."""
    g = m.mesh_graph[m.mesh_graphadr[mesh_id]:]
    nv, nf = int(g[0]), int(g[1])
    faces = np.asarray(g[2 + 3 * nv + 3 * nf: 2 + 3 * nv + 6 * nf], dtype=np.int64).reshape(nf, 3)
    verts = m.mesh_vert[m.mesh_vertadr[mesh_id]: m.mesh_vertadr[mesh_id] + m.mesh_vertnum[mesh_id]]
    return np.asarray(verts, dtype=np.float64)[faces]


def _on_triangles(tri: np.ndarray, n: int, rng) -> np.ndarray:
    """n random points on the triangles (F, 3, 3), area-weighted."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    t = rng.choice(len(tri), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return a[t] + u[:, None] * (b[t] - a[t]) + v[:, None] * (c[t] - a[t])


def plant_geom_points(q, per_geom: int, seed: int) -> dict[str, np.ndarray]:
    """Per body of the UR5's MuJoCo plant (UR5().mujoco_model()), random points on what each of its colliding geoms
    collides (a mesh: its convex hull's faces, the hull's vertices too; a box: its faces), in the world at joint
    angles q, placed by MuJoCo's own kinematics. The fixed base is left out."""
    m = UR5().mujoco_model()
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    rng = np.random.default_rng(seed)
    out: dict[str, list[np.ndarray]] = {}
    for g in range(m.ngeom):
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g]))
        if body == "base_link" or m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
            continue
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            tri = hull_faces(m, int(m.geom_dataid[g]))
            local = np.concatenate([_on_triangles(tri, per_geom, rng), tri.reshape(-1, 3)])
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            h = m.geom_size[g]
            local = (rng.random((per_geom, 3)) * 2 - 1) * h
            axis = rng.integers(3, size=per_geom)
            local[np.arange(per_geom), axis] = np.where(rng.random(per_geom) < 0.5, -1, 1) * h[axis]
        else:
            raise AssertionError(f"geom {g} of {body}: type {m.geom_type[g]}, expected meshes and a box")
        world = local @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        out.setdefault(body, []).append(world)
    return {k: np.concatenate(v) for k, v in out.items()}


def test_the_ur5_has_spheres_for_every_moving_link(mesh_spheres, plant_spheres, model, geometry):
    """"ur5" is an arm with spheres; both files hold every link that moves and has collision geometry (shoulder ..
    wrist 3 and ee_link's 1 cm box) and no other; each record says every vertex covered, none outside."""
    assert "ur5" in ARMS and spheres_path("ur5").name == "ur5_link_spheres.json"
    assert plant_spheres_path("ur5").name == "ur5_link_spheres_plant.json"
    with_geometry = {model.frames[g.parentFrame].name for g in geometry.geometryObjects
                     if model.frames[g.parentFrame].parentJoint > 0}
    assert with_geometry == MOVING_LINKS
    verts, _ = _world_points(model, geometry, np.zeros(model.nq))
    for spheres, flag in ((mesh_spheres, ""), (plant_spheres, " --cover-primitives")):
        assert set(spheres.links) == MOVING_LINKS
        assert spheres.generated_by.startswith(f"scripts/fit_link_spheres.py --arm ur5{flag}")
        for name, rec in spheres.coverage.items():
            assert rec["covered"] == rec["vertices"] and rec["max_outside_m"] == 0.0, name
            assert 0 < rec["excess_volume_m3"] < rec["spheres_volume_m3"], name
            assert 1 <= len(spheres.links[name]) <= 6 and np.all(spheres.links[name][:, 3] > 0), name
    for name, rec in mesh_spheres.coverage.items():
        assert rec["vertices"] == len(verts[name]), name
        assert rec["mesh_volume_m3"] < rec["spheres_volume_m3"], name
    for name, rec in plant_spheres.coverage.items():  # the mesh and its hull (ee_link: its box, twice)
        assert rec["primitive_shapes"] == 1 and rec["parts"] == 2, name
        assert rec["primitive_surface_covered"] >= 0.999 * rec["primitive_surface_samples"], name
        assert rec["primitive_surface_max_outside_m"] < 5e-4, name


@pytest.mark.parametrize("which", ["mesh", "plant"])
def test_every_vertex_covered_in_the_world_at_random_q(which, request, model, geometry):
    """At q = 0 and five random q, every collision-mesh vertex placed by Pinocchio's geometry placements (oMg) lies
    inside its link's spheres placed by world_spheres (link frames, oMf), for both files."""
    spheres = request.getfixturevalue(f"{which}_spheres")
    rng = np.random.default_rng(21)
    for q in [np.zeros(model.nq)] + [_random_q(model, rng) for _ in range(5)]:
        verts, _ = _world_points(model, geometry, q)
        for name, (c, r) in _per_link(spheres, model, q).items():
            worst = _outside(verts[name], c, r).max()
            assert worst <= TOL_M, (which, name, worst)


def test_mesh_surface_covered_to_a_millimetre(mesh_spheres, model, geometry):
    """Random points on every collision surface lie within 1 mm of the mesh file's spheres at a random q."""
    q = _random_q(model, np.random.default_rng(23))
    _, surf = _world_points(model, geometry, q, surface_per_part=4000, seed=5)
    for name, (c, r) in _per_link(mesh_spheres, model, q).items():
        worst = _outside(surf[name], c, r).max()
        assert worst <= SURFACE_TOL_M, (name, worst)


def test_plant_geoms_covered_in_the_world_at_random_q(plant_spheres, mesh_spheres, model):
    """At q = 0 and five random q, random points on the convex hull of every plant mesh geom (and ee_link's box),
    placed by MuJoCo, lie within 1 mm of their link's plant spheres placed by Pinocchio: what the plant collides is
    inside what the cost sees. The mesh file's spheres miss the hulls by more than 1 cm (the hulls fill the links'
    concave sides), which is why the solver loads the plant file."""
    rng = np.random.default_rng(22)
    for i, q in enumerate([np.zeros(model.nq)] + [_random_q(model, rng) for _ in range(5)]):
        points = plant_geom_points(q, 3000, seed=i)
        assert set(points) == MOVING_LINKS
        for name, (c, r) in _per_link(plant_spheres, model, q).items():
            worst = _outside(points[name], c, r).max()
            assert worst <= SURFACE_TOL_M, (name, worst)
        if i == 0:
            worst = max(_outside(points[n], *cr).max() for n, cr in _per_link(mesh_spheres, model, q).items())
            assert worst > 0.01, worst


def test_mujoco_hull_contains_the_mesh():
    """The faces read from mesh_graph are the convex hull of the mesh MuJoCo collides: every vertex of the mesh lies
    on or behind every face's plane, and the faces' vertices are mesh vertices."""
    m = UR5().mujoco_model()
    for mesh_id in range(m.nmesh):
        tri = hull_faces(m, mesh_id)
        verts = m.mesh_vert[m.mesh_vertadr[mesh_id]: m.mesh_vertadr[mesh_id] + m.mesh_vertnum[mesh_id]]
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        side = np.einsum("fi,vfi->vf", normal, verts[:, None, :] - tri[None, :, 0, :])
        # one sign per face (the hull's faces are not oriented here): every vertex on one side of it
        assert np.all((side.max(axis=0) < 1e-6) | (side.min(axis=0) > -1e-6)), m.mesh(mesh_id).name
        assert len(tri) > 100


@pytest.mark.parametrize("which", ["mesh", "plant"])
def test_every_ur5_sphere_is_needed(which, request, model, geometry):
    """Without any one sphere, some point of its link's mesh (and, for the plant file, of its hull) is left more
    than 1 mm outside: the coverage checks above fail when any sphere is removed from a file."""
    spheres = request.getfixturevalue(f"{which}_spheres")
    q = np.zeros(model.nq)
    verts, surf = _world_points(model, geometry, q, surface_per_part=20000, seed=7)
    prims = plant_geom_points(q, 20000, seed=8) if which == "plant" else None
    for name, (c, r) in _per_link(spheres, model, q).items():
        points = np.concatenate([verts[name], surf[name]] + ([prims[name]] if prims is not None else []))
        if len(r) == 1:  # ee_link's box: its one sphere is all that covers it
            assert len(points) > 0
            continue
        for i in range(len(r)):
            keep = np.arange(len(r)) != i
            assert _outside(points, c[keep], r[keep]).max() > SURFACE_TOL_M, (which, name, i)


def test_the_ur5_solver_loads_its_plant_spheres():
    """model.robot = "ur5" gives the collision cost the UR5's plant file, and its joint frames agree with Pinocchio."""
    js = arm_spheres(load_config(overrides=['model.robot="ur5"']))
    shipped = load_link_spheres("ur5", path=plant_spheres_path("ur5"))
    assert len(js.radius) == shipped.count and set(js.link) == MOVING_LINKS
    assert set(js.joint.tolist()) <= set(range(1, 7)) and 6 in set(js.joint.tolist())


@pytest.mark.parametrize("precision", PRECISIONS)
def test_kernel_sphere_centres_match_the_twin_and_pinocchio(precision, plant_spheres, model, rng):
    """The kernels' world centres of the UR5's spheres (sphere_centres_kernel: the chain joint by joint, each centre
    in its z-aligned joint frame, as the rollout places them) equal the NumPy twin's (reference.arm_sphere_centres)
    and Pinocchio's frame placements on 200 fresh random q: float64 to 1e-12 m, float32 to 2e-6 m. The UR5's joints
    turn about y as well as z, so a centre left in the URDF joint frame is caught here (the FR3's all turn about z)."""
    from shared.link_spheres import world_spheres

    ks = kernel_set(precision)
    chain = UR5().kinematic_chain()
    js = joint_frame_spheres(plant_spheres, model)
    spheres = ks.collision.ArmSpheres(js, chain)
    cfg = load_config(overrides=['model.robot="ur5"'])
    params = ks.collision.make_collision_params(cfg, spheres, _empty_world(ks, "cpu"),
                                                wp.zeros(1, dtype=ks.dtypes.scalar), "cpu")
    q = rng.uniform(chain.lower_rad, chain.upper_rad, (200, chain.dof))
    got = ks.collision.sphere_centres(ks.kinematics.make_chain(chain, "cpu"), params, spheres, q, "cpu")
    twin = ref.arm_sphere_centres(chain, js, q)
    tol = 1e-12 if precision == "float64" else 2e-6
    np.testing.assert_allclose(got, twin, atol=tol, rtol=0)
    data = model.createData()
    for i in range(0, 200, 40):
        expect, _ = world_spheres(plant_spheres, model, data, q[i])
        np.testing.assert_allclose(twin[i], expect, atol=1e-12, rtol=0)


def test_fit_script_reads_the_plant_hulls():
    """The fit script's plant shapes for the UR5 are MuJoCo's hulls as closed outward polyhedra in the link frame:
    each contains every vertex of its link's mesh (as the script reads it from the URDF), its vertices are mesh
    vertices, and its volume is at least the mesh's."""
    parts = fit.collision_parts("ur5")
    hulls = fit.primitive_meshes("ur5")
    assert set(hulls) == set(parts) == MOVING_LINKS
    for name, (hull,) in hulls.items():
        fit.check_closed(hull, name)
        mesh = parts[name][0]
        normal, offset = fit.hull_planes(hull)
        assert np.max(mesh.vertices @ normal.T - offset) < 1e-7, name
        nearest = np.min(np.linalg.norm(hull.vertices[:, None] - mesh.vertices[None], axis=-1), axis=1)
        assert nearest.max() < 1e-7, name
        assert fit.mesh_volume(hull) >= fit.mesh_volume(mesh) - 1e-12, name


def test_fit_script_small_ur5_run_covers_the_hulls(tmp_path, model, geometry):
    """A small --arm ur5 --cover-primitives run writes a file the loader accepts, whose spheres cover every mesh
    vertex and the plant's hull points of its links."""
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "spheres.json"
    script = Path(__file__).resolve().parents[1] / "scripts" / "fit_link_spheres.py"
    proc = subprocess.run([sys.executable, str(script), "--arm", "ur5", "--cover-primitives", "--links", "forearm_link",
                           "ee_link", "--max-spheres", "2", "--steps", "10", "--mc-samples", "2000",
                           "--measure-samples", "10000", "--out", str(out)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    spheres = load_link_spheres("ur5", path=out, model=model)
    assert set(spheres.links) == {"forearm_link", "ee_link"}
    q = _random_q(model, np.random.default_rng(4))
    verts, _ = _world_points(model, geometry, q)
    hull = plant_geom_points(q, 2000, seed=1)
    for name, (c, r) in _per_link(spheres, model, q).items():
        assert _outside(verts[name], c, r).max() <= TOL_M, name
        assert _outside(hull[name], c, r).max() <= SURFACE_TOL_M, name
