"""The link spheres the obstacle collision cost uses (shared/data/fr3_link_spheres_plant.json, written by
``scripts/fit_link_spheres.py --cover-primitives``): they cover each link's mesh and the MuJoCo plant's own collision
geoms, recomputed here from the compiled plant model and placed in the world by MuJoCo, independently of the fit
script and of Pinocchio's link frames the spheres use."""

from __future__ import annotations

import numpy as np
import pytest

from harness import sphere_fit as fit

from shared.link_spheres import load_link_spheres, plant_spheres_path, spheres_path
from shared.arms.fr3 import FR3
from tests.test_link_spheres import SURFACE_TOL_M, TOL_M, _outside, _per_link, _random_q, _world_points



@pytest.fixture(scope="module")
def model():
    return FR3().pinocchio_model()


@pytest.fixture(scope="module")
def geometry(model):
    import pinocchio as pin

    from shared.arms.base import robot_data_file

    urdf = robot_data_file("urdf/panda.urdf")
    return pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.COLLISION, package_dirs=[str(urdf.parents[4])])


@pytest.fixture(scope="module")
def plant_spheres(model):
    return load_link_spheres("fr3", path=plant_spheres_path("fr3"), model=model)


def plant_geom_points(q, per_geom, seed):
    """Per body of the MuJoCo plant (FR3().mujoco_model(), the geoms its contacts use), random points on
    each of its geoms' surfaces in the world at joint angles q, placed by MuJoCo's own kinematics. The fixed base
    (panda_link0) is left out: no sphere can move it away from an obstacle."""
    import mujoco

    m = FR3().mujoco_model()
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    rng = np.random.default_rng(seed)
    out: dict[str, list[np.ndarray]] = {}
    for g in range(m.ngeom):
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g]))
        if body == "panda_link0" or m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
            continue
        size = m.geom_size[g]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
            u = rng.normal(size=(per_geom, 3))
            local = size[0] * u / np.linalg.norm(u, axis=1, keepdims=True)
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            phi, z = rng.random(per_geom) * 2 * np.pi, (rng.random(per_geom) * 2 - 1) * size[1]
            rho, phi2 = size[0] * np.sqrt(rng.random(per_geom)), rng.random(per_geom) * 2 * np.pi
            local = np.concatenate([np.column_stack([size[0] * np.cos(phi), size[0] * np.sin(phi), z]),
                                    np.column_stack([rho * np.cos(phi2), rho * np.sin(phi2),
                                                     np.where(rng.random(per_geom) < 0.5, -size[1], size[1])])])
        else:
            raise AssertionError(f"geom {g} of {body}: type {m.geom_type[g]}, expected spheres and cylinders")
        world = local @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        out.setdefault(body, []).append(world)
    return {k: np.concatenate(v) for k, v in out.items()}


def test_plant_file_covers_every_link_the_plant_collides(plant_spheres, model):
    """Every body of the plant with collision geoms (except the fixed base) has spheres in the plant file, and its
    coverage record says every mesh vertex and all but a few of the 40000 random points per primitive are covered,
    none more than 0.5 mm outside."""
    assert plant_spheres_path("fr3").name == "fr3_link_spheres_plant.json" != spheres_path("fr3").name
    assert set(plant_geom_points(np.zeros(7), 10, 0)) == set(plant_spheres.links)
    assert plant_spheres.generated_by.startswith("scripts/fit_link_spheres.py --cover-primitives")
    for name, rec in plant_spheres.coverage.items():
        assert rec["covered"] == rec["vertices"] and rec["max_outside_m"] == 0.0, name
        assert rec["primitive_shapes"] >= 3, name
        assert rec["primitive_surface_covered"] >= 0.999 * rec["primitive_surface_samples"], name
        assert rec["primitive_surface_max_outside_m"] < 5e-4, name


def test_plant_geoms_covered_in_the_world_at_random_q(plant_spheres, model):
    """At q = 0 and five random q, random points on every plant geom, placed by MuJoCo, lie within 1 mm of their
    link's spheres placed by Pinocchio (world_spheres): what the plant collides is inside what the cost sees.
    The mesh-fitted file fails this by centimetres (the reason the solver loads the plant file)."""
    rng = np.random.default_rng(12)
    mesh_only = load_link_spheres("fr3", model=model)
    for i, q in enumerate([np.zeros(model.nq)] + [_random_q(model, rng) for _ in range(5)]):
        points = plant_geom_points(q, 3000, seed=i)
        for name, (c, r) in _per_link(plant_spheres, model, q).items():
            worst = _outside(points[name], c, r).max()
            assert worst <= SURFACE_TOL_M, (name, worst)
        if i == 0:
            worst = max(_outside(points[n], *cr).max() for n, cr in _per_link(mesh_only, model, q).items())
            assert worst > 0.02, worst


def test_plant_file_still_covers_the_meshes(plant_spheres, model, geometry):
    """Every vertex of every collision mesh (placed by Pinocchio's geometry placements) lies inside its link's
    plant spheres, at q = 0 and random q, as for the mesh-fitted file."""
    rng = np.random.default_rng(13)
    for q in [np.zeros(model.nq)] + [_random_q(model, rng) for _ in range(3)]:
        verts, _ = _world_points(model, geometry, q)
        for name, (c, r) in _per_link(plant_spheres, model, q).items():
            assert _outside(verts[name], c, r).max() <= TOL_M, name


def test_every_plant_sphere_is_needed(plant_spheres, model, geometry):
    """Without any one sphere, some point of its link's mesh or plant geoms is left more than 1 mm outside (so the
    coverage checks above fail when a sphere is removed from the file)."""
    q = np.zeros(model.nq)
    verts, surf = _world_points(model, geometry, q, surface_per_part=20000, seed=7)
    prims = plant_geom_points(q, 20000, seed=8)
    for name, (c, r) in _per_link(plant_spheres, model, q).items():
        points = np.concatenate([verts[name], surf[name], prims[name]])
        for i in range(len(r)):
            keep = np.arange(len(r)) != i
            assert _outside(points, c[keep], r[keep]).max() > SURFACE_TOL_M, (name, i)


def test_circumscribed_primitive_meshes_contain_their_shapes():
    """The fit's polyhedra for the primitives are closed, contain the exact sphere and cylinder (every point of the
    exact surface is inside or on them) and reach at most 0.46 % (sphere) and 0.22 % (cylinder) of the radius
    beyond."""
    rng = np.random.default_rng(1)
    sphere = fit.circumscribed_sphere_mesh(0.09)
    fit.check_closed(sphere, "sphere")
    assert np.linalg.norm(sphere.vertices, axis=1).max() <= 0.09 * 1.0046
    u = rng.normal(size=(3000, 3))
    on = 0.0899 * u / np.linalg.norm(u, axis=1, keepdims=True)  # just inside the exact surface
    assert fit.inside_mesh(sphere, on).all()
    cyl = fit.circumscribed_cylinder_mesh(0.05, 0.1)
    fit.check_closed(cyl, "cylinder")
    assert np.linalg.norm(cyl.vertices[:, :2], axis=1).max() <= 0.05 * 1.0022
    phi, z = rng.random(3000) * 2 * np.pi, (rng.random(3000) * 2 - 1) * 0.0999
    assert fit.inside_mesh(cyl, np.column_stack([0.0499 * np.cos(phi), 0.0499 * np.sin(phi), z])).all()
    assert fit.mesh_volume(cyl) == pytest.approx(np.pi * 0.05 ** 2 * 0.2, rel=3e-3)
