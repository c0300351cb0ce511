"""The arm's links as spheres (issue 15): the shipped file, its coverage recomputed from the meshes in the world,
the loader's checks, and the fit script's geometry against independent NumPy references."""

from __future__ import annotations

import copy
import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harness import sphere_fit as fit

from shared.errors import ModelError
from shared.link_spheres import (FRAME_CONVENTION, LinkSpheresError, joint_frame_spheres, load_link_spheres,
                                 parse_link_spheres, spheres_path, world_spheres)
from shared.arms.fr3 import FR3
from shared.arms.base import robot_data_file

ROOT = Path(__file__).resolve().parents[1]

TOL_M = 1e-9  # a vertex is covered when |v - c| <= r + TOL_M for some sphere
SURFACE_TOL_M = 1e-3  # random surface points: the fit covers a 2 mm grid of the surface, not every point


@pytest.fixture(scope="module")
def model():
    return FR3().pinocchio_model()


@pytest.fixture(scope="module")
def geometry(model):
    """panda.urdf's collision geometry (the FR3's meshes) on the FR3 model, read here without the fit script."""
    import pinocchio as pin

    urdf = robot_data_file("urdf/panda.urdf")
    return pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.COLLISION, package_dirs=[str(urdf.parents[4])])


@pytest.fixture(scope="module")
def shipped(model):
    return load_link_spheres("fr3", model=model)


def _local_shape(g):
    """(vertices (n, 3), surface sampler) of one geometry object, in its own frame."""
    import coal

    geo = g.geometry
    if isinstance(geo, coal.Box):
        h = np.asarray(geo.halfSide)
        verts = np.array(list(itertools.product(*[(-x, x) for x in h])))
        areas = np.array([h[1] * h[2], h[0] * h[2], h[0] * h[1]])

        def sample(n, rng):
            p = (rng.random((n, 3)) * 2 - 1) * h
            axis = rng.choice(3, size=n, p=areas / areas.sum())
            p[np.arange(n), axis] = np.where(rng.random(n) < 0.5, -1, 1) * h[axis]
            return p

        return verts, sample
    verts = np.array(geo.vertices())
    tris = np.array([[geo.tri_indices(i)[j] for j in range(3)] for i in range(geo.num_tris)])

    def sample(n, rng):
        a, b, c = (verts[tris[:, i]] for i in range(3))
        area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
        t = rng.choice(len(tris), size=n, p=area / area.sum())
        u, v = rng.random(n), rng.random(n)
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        return a[t] + u[:, None] * (b[t] - a[t]) + v[:, None] * (c[t] - a[t])

    return verts, sample


def _world_points(model, geometry, q, surface_per_part=0, seed=0):
    """Per link, its collision vertices and (optionally) random surface points in the world at q, placed by
    Pinocchio's geometry placements (oMg), independently of the link frames the spheres use."""
    import pinocchio as pin

    data, gdata = model.createData(), geometry.createData()
    pin.forwardKinematics(model, data, q)
    pin.updateGeometryPlacements(model, data, geometry, gdata)
    rng = np.random.default_rng(seed)
    verts, surf = {}, {}
    for i, g in enumerate(geometry.geometryObjects):
        link = model.frames[g.parentFrame].name
        rot, pos = np.asarray(gdata.oMg[i].rotation), np.asarray(gdata.oMg[i].translation)
        v, sampler = _local_shape(g)
        verts.setdefault(link, []).append(v @ rot.T + pos)
        if surface_per_part:
            surf.setdefault(link, []).append(sampler(surface_per_part, rng) @ rot.T + pos)
    return ({k: np.concatenate(v) for k, v in verts.items()}, {k: np.concatenate(v) for k, v in surf.items()})


def _outside(points, centres, radii):
    """Per point, how far [m] it lies outside the union of the spheres (<= 0: covered)."""
    return np.min(np.linalg.norm(points[:, None] - centres[None], axis=-1) - radii[None], axis=1)


def _random_q(model, rng):
    return model.lowerPositionLimit + rng.random(model.nq) * (model.upperPositionLimit - model.lowerPositionLimit)


def _per_link(spheres, model, q):
    names, _, _ = spheres.flat()
    world, radii = world_spheres(spheres, model, model.createData(), q)
    idx = {}
    for i, n in enumerate(names):
        idx.setdefault(n, []).append(i)
    return {n: (world[i], radii[i]) for n, i in idx.items()}


def test_shipped_file_has_every_moving_link_with_geometry(shipped, model, geometry):
    """Every link that moves and has collision geometry (links 1-7, the hand, both fingers) has spheres; no other."""
    with_geometry = {model.frames[g.parentFrame].name for g in geometry.geometryObjects
                     if model.frames[g.parentFrame].parentJoint > 0}
    assert set(shipped.links) == with_geometry
    assert {"panda_link1", "panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger"} <= set(shipped.links)
    assert spheres_path("fr3").name == "fr3_link_spheres.json"
    for name, s in shipped.links.items():
        assert 1 <= len(s) <= 8, name
        assert np.all(s[:, 3] > 0)


def test_coverage_record_says_every_vertex_covered(shipped, model, geometry):
    """The shipped record: all vertices covered, none outside, volumes positive and consistent."""
    verts, _ = _world_points(model, geometry, np.zeros(model.nq))
    for name, rec in shipped.coverage.items():
        assert rec["vertices"] == len(verts[name]), name
        assert rec["covered"] == rec["vertices"] and rec["max_outside_m"] == 0.0, name
        assert 0 < rec["mesh_volume_m3"] < rec["spheres_volume_m3"], name
        assert 0 < rec["excess_volume_m3"] < rec["spheres_volume_m3"], name
        # union = mesh + excess - uncovered, up to the Monte Carlo errors of the two estimates
        gap = rec["spheres_volume_m3"] - (rec["mesh_volume_m3"] + rec["excess_volume_m3"]
                                          - rec["uncovered_mesh_volume_m3"])
        assert abs(gap) < 6 * rec["volume_std_error_m3"] + 0.01 * rec["mesh_volume_m3"], (name, gap)


def test_every_vertex_covered_in_the_world_at_random_q(shipped, model, geometry):
    """At random q, every mesh vertex placed by Pinocchio's geometry placements lies inside the link's spheres
    placed by world_spheres (link frames): the frame convention is right, and the coverage recomputed holds."""
    rng = np.random.default_rng(11)
    for q in [np.zeros(model.nq)] + [_random_q(model, rng) for _ in range(5)]:
        verts, _ = _world_points(model, geometry, q)
        spheres = _per_link(shipped, model, q)
        for name, (c, r) in spheres.items():
            worst = _outside(verts[name], c, r).max()
            assert worst <= TOL_M, (name, worst)


def test_surface_covered_to_a_millimetre(shipped, model, geometry):
    """Random points on every collision surface lie within 1 mm of the spheres (the fit covers a 2 mm grid)."""
    q = _random_q(model, np.random.default_rng(3))
    _, surf = _world_points(model, geometry, q, surface_per_part=4000, seed=5)
    for name, (c, r) in _per_link(shipped, model, q).items():
        worst = _outside(surf[name], c, r).max()
        assert worst <= SURFACE_TOL_M, (name, worst)
        assert worst <= shipped.coverage[name]["surface_max_outside_m"] + SURFACE_TOL_M


def test_every_sphere_is_needed(shipped, model, geometry):
    """Without any one sphere, some vertex or surface point of its link is left more than 1 mm outside (so the
    coverage checks above fail when any sphere is removed from the file)."""
    q = np.zeros(model.nq)
    verts, surf = _world_points(model, geometry, q, surface_per_part=20000, seed=7)
    for name, (c, r) in _per_link(shipped, model, q).items():
        points = np.concatenate([verts[name], surf[name]])
        for i in range(len(r)):
            keep = np.arange(len(r)) != i
            assert _outside(points, c[keep], r[keep]).max() > SURFACE_TOL_M, (name, i)


def test_joint_frame_spheres_agree_with_world_spheres(shipped, model):
    """joint_frame_spheres placed by oMi agree with world_spheres (oMf) to 1e-12 m."""
    js = joint_frame_spheres(shipped, model)
    q = _random_q(model, np.random.default_rng(2))
    data = model.createData()
    world, radii = world_spheres(shipped, model, data, q)
    via_joint = np.array([np.asarray(data.oMi[int(j)].rotation) @ c + np.asarray(data.oMi[int(j)].translation)
                          for j, c in zip(js.joint, js.centre, strict=True)])
    np.testing.assert_allclose(via_joint, world, atol=1e-12)
    np.testing.assert_array_equal(js.radius, radii)
    assert set(js.joint.tolist()) <= set(range(1, model.njoints))


def test_world_spheres_rejects_bad_q(shipped, model):
    """A q of the wrong length or with a NaN is a ModelError naming q."""
    for q in (np.zeros(6), np.array([0, 0, 0, np.nan, 0, 0, 0.0])):
        with pytest.raises(ModelError, match="q has shape"):
            world_spheres(shipped, model, model.createData(), q)


def _mutations():
    def setp(path, value):
        def f(d):
            obj = d
            for k in path[:-1]:
                obj = obj[k]
            obj[path[-1]] = value
        return f

    return [
        ("arm", setp(["arm"], "panda"), "arm"),
        ("frame_convention", setp(["frame_convention"], "joint frames"), "frame_convention"),
        ("links", setp(["links"], {}), "links"),
        ("unknown frame", lambda d: d["links"].update(panda_link9=[[0, 0, 0, 0.1]]), "links['panda_link9']"),
        ("nan centre", setp(["links", "panda_link3", 0, 1], float("nan")), "links['panda_link3'][0][1]"),
        ("zero radius", setp(["links", "panda_link3", 1, 3], 0.0), "links['panda_link3'][1][3]"),
        ("negative radius", setp(["links", "panda_hand", 0, 3], -0.05), "links['panda_hand'][0][3]"),
        ("three numbers", setp(["links", "panda_link1", 0], [0.0, 0.0, 0.1]), "links['panda_link1'][0]"),
        ("bool", setp(["links", "panda_link1", 0, 0], True), "links['panda_link1'][0][0]"),
        ("string", setp(["links", "panda_link1", 0, 2], "0.1"), "links['panda_link1'][0][2]"),
        ("empty link", setp(["links", "panda_link2"], []), "links['panda_link2']"),
        ("no coverage", lambda d: d["coverage"].pop("panda_link4"), "coverage['panda_link4']"),
        ("coverage key", lambda d: d["coverage"]["panda_link4"].pop("covered"), "coverage['panda_link4']['covered']"),
        ("inf coverage", setp(["coverage", "panda_link5", "max_outside_m"], float("inf")),
         "coverage['panda_link5']['max_outside_m']"),
        ("missing key", lambda d: d.pop("generated_by"), "generated_by"),
    ]


@pytest.mark.parametrize("label,mutate,field", _mutations(), ids=[m[0] for m in _mutations()])
def test_loader_rejects_bad_files_naming_the_field(model, label, mutate, field):
    """Each malformed document is a LinkSpheresError naming its field; the document itself is left unchanged."""
    data = json.loads(spheres_path("fr3").read_text())
    mutate(data)
    before = copy.deepcopy(data)
    with pytest.raises(LinkSpheresError) as err:
        parse_link_spheres(data, model, "fr3", "test")
    assert err.value.field == field
    assert field in str(err.value) and "expected" in str(err.value)
    assert json.dumps(data, sort_keys=True) == json.dumps(before, sort_keys=True)


def test_loader_accepts_the_shipped_document(model):
    """The shipped document parses unchanged, with the documented frame convention."""
    data = json.loads(spheres_path("fr3").read_text())
    assert data["frame_convention"] == FRAME_CONVENTION
    parsed = parse_link_spheres(data, model)
    assert parsed.count == sum(len(v) for v in data["links"].values())
    assert data["generated_by"].startswith("scripts/fit_link_spheres.py")


def _winding_inside(mesh, points):
    """NumPy reference: inside when the winding number (solid angles, Van Oosterom-Strackee) exceeds 1/2."""
    tri = mesh.vertices[mesh.triangles]
    a, b, c = (tri[None, :, i] - points[:, None] for i in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    det = np.einsum("nmi,nmi->nm", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("nmi,nmi->nm", a, b) * lc + np.einsum("nmi,nmi->nm", b, c) * la
           + np.einsum("nmi,nmi->nm", c, a) * lb)
    return np.arctan2(det, den).sum(axis=1) / (2 * np.pi) > 0.5


def test_fit_geometry_against_references():
    """The script's meshes are closed with the divergence-theorem volume of a box exact; its ray-parity inside test
    agrees with the winding number on random points; its link-frame vertices equal the STL file's."""
    parts = fit.collision_parts("fr3")
    box = fit.box_mesh(np.array([0.01, 0.02, 0.03]))
    assert fit.mesh_volume(box) == pytest.approx(0.02 * 0.04 * 0.06, rel=1e-12)
    rng = np.random.default_rng(0)
    for name in ("panda_link1", "panda_link6", "panda_hand"):
        mesh = parts[name][0]
        lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
        pts = lo - 0.01 + rng.random((2000, 3)) * (hi - lo + 0.02)
        ref = _winding_inside(mesh, pts)
        assert 0.1 < ref.mean() < 0.9
        np.testing.assert_array_equal(fit.inside_mesh(mesh, pts), ref)
    # links 1-7 have their link frame at their joint: the vertices are the STL file's (binary STL, merged)
    raw = np.frombuffer(robot_data_file("meshes/collision/link3.stl").read_bytes()[84:],
                        dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    stl = np.unique(raw["v"].reshape(-1, 3).astype(np.float64), axis=0)
    np.testing.assert_allclose(np.unique(parts["panda_link3"][0].vertices, axis=0), stl, atol=1e-7)


def test_cover_and_shrink_keep_every_point_covered():
    """cover() covers every point; shrink() never grows a radius and keeps every point covered."""
    rng = np.random.default_rng(4)
    points = rng.normal(size=(500, 3)) * [0.1, 0.03, 0.03]
    centres = rng.normal(size=(5, 3)) * 0.05
    radii = fit.cover(points, centres, np.zeros(5))
    assert _outside(points, centres[np.isfinite(radii)], radii[np.isfinite(radii)]).max() <= 0.0
    shrunk = fit.shrink(points, centres, radii)
    assert np.all(shrunk <= radii)
    live = np.isfinite(shrunk)
    assert _outside(points, centres[live], shrunk[live]).max() <= 0.0


def test_excess_gradient_matches_finite_differences():
    """The analytic gradient of the smoothed excess volume matches central differences of the same smoothed
    volume computed here (sigmoid indicators, union 1 - prod(1 - s))."""
    rng = np.random.default_rng(6)
    samples = rng.random((3000, 3)) * 0.2 - 0.1
    inside = np.linalg.norm(samples, axis=1) < 0.04
    mc = fit.MonteCarlo(samples, inside, 0.2**3 / 3000, np.full(3, -0.1), np.full(3, 0.1))
    centres = rng.normal(size=(3, 3)) * 0.03
    radii = np.array([0.05, 0.04, 0.03])
    tau = 0.005

    def smooth(c, r):
        d = np.linalg.norm(samples[:, None] - c[None], axis=-1)
        s = 1 / (1 + np.exp(-(r[None] - d) / tau))
        return np.sum((1 - np.prod(1 - s, axis=1)) * ~inside) * mc.sample_volume_m3

    _, d_c, d_r = mc.excess_gradient(centres, radii, tau)
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        assert d_r[j] == pytest.approx((smooth(centres, radii + e) - smooth(centres, radii - e)) / (2 * h), rel=1e-5)
        for i in range(3):
            dc = np.zeros((3, 3))
            dc[j, i] = h
            fd = (smooth(centres + dc, radii) - smooth(centres - dc, radii)) / (2 * h)
            assert d_c[j, i] == pytest.approx(fd, rel=1e-4, abs=1e-9)


def test_fit_script_small_run_covers_and_loads(tmp_path, model, geometry):
    """A small run of the script writes a file the loader accepts whose spheres cover every vertex of its links."""
    out = tmp_path / "spheres.json"
    cmd = [sys.executable, str(ROOT / "scripts" / "fit_link_spheres.py"), "--links", "panda_link7",
           "panda_leftfinger", "--max-spheres", "3", "--steps", "15", "--mc-samples", "3000",
           "--measure-samples", "20000", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    spheres = load_link_spheres("fr3", path=out, model=model)
    assert set(spheres.links) == {"panda_link7", "panda_leftfinger"}
    assert spheres.generated_by.startswith("scripts/fit_link_spheres.py --links panda_link7")
    q = _random_q(model, np.random.default_rng(9))
    verts, _ = _world_points(model, geometry, q)
    for name, (c, r) in _per_link(spheres, model, q).items():
        assert len(r) <= 3
        assert _outside(verts[name], c, r).max() <= TOL_M, name
        assert spheres.coverage[name]["covered"] == spheres.coverage[name]["vertices"] == len(verts[name])


def test_fit_script_refuses_bad_flags(tmp_path):
    """An unknown link or a cap below 1 is refused with the flag named, and nothing is written."""
    out = tmp_path / "x.json"
    script = str(ROOT / "scripts" / "fit_link_spheres.py")
    for args, flag in ((["--links", "panda_link9"], "--links"), (["--max-spheres", "0"], "--max-spheres")):
        proc = subprocess.run([sys.executable, script, *args, "--out", str(out)], capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 2 and flag in proc.stderr
        assert not out.exists()
