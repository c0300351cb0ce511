"""simppi-arm (harness.arm_setup): one command derives what an arm file needs, checked against exact evidence.

The arm is the UFactory xArm 7 of example-robot-data (docs/arm_files/xarm7.toml), which simppi does not ship and
whose link6 collision mesh is not closed; the settings are tiny so that the whole command takes seconds here.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from harness.arm_setup import collision_net as cn
from harness.arm_setup.cli import main
from harness.arm_setup.pipeline import (BASE_SPHERES, NETWORK, PLANT_SPHERES, REPORT_JSON, Settings, StartSettings,
                                        StepFailed, setup_arm)
from harness.sphere_fit.cli import FitSettings
from shared.arms import SHIPPED, arms
from shared.arms.arm_file import load_arm_file
from shared.arms.urdf_arm import UrdfArm
from shared.self_collision import CollisionChecker, SelfCollisionNet

ROOT = Path(__file__).resolve().parents[1]
XARM7 = ROOT / "docs" / "arm_files" / "xarm7.toml"
TINY = Settings(start=StartSettings(samples=300), net=cn.NetSettings(samples=4000, test_samples=2000, epochs=30),
                spheres=FitSettings(max_spheres=2, spacing_mm=10.0, fit_spacing_mm=15.0, steps=5, mc_samples=2000,
                                    measure_samples=5000), workers=1)
# The bar a network must clear against exact labels on fresh uniform configurations (9 % of the xArm 7's collide):
# the tiny network (4000 + 4000 samples, 30 epochs) reaches recall 0.95-0.97 and accuracy 0.8-0.85 here.
RECALL_BAR, ACCURACY_BAR = 0.9, 0.7


@pytest.fixture(autouse=True)
def _registry_as_shipped():
    """Each test's registrations end with it: the registry holds the shipped arms again."""
    yield
    for name in [n for n in arms if n not in SHIPPED]:
        del arms[name]


@pytest.fixture(scope="module")
def derived(tmp_path_factory):
    """simppi-arm on the xArm 7 (tiny settings) into a fresh folder: (folder, report, log lines)."""
    out = tmp_path_factory.mktemp("xarm7")
    lines: list[str] = []
    report = setup_arm(XARM7, out, TINY, log=lines.append)
    return out, report, lines


@pytest.fixture(scope="module")
def fresh_labels():
    """2000 uniform configurations of the xArm 7 (seed 99, drawn by no step) and their exact distances."""
    arm = UrdfArm(arm_file=load_arm_file(XARM7))
    q = np.random.default_rng(99).uniform(arm.limits.lower_rad, arm.limits.upper_rad, size=(2000, arm.dof))
    return q, CollisionChecker(arm).distances(q)


def recall_accuracy(net: SelfCollisionNet, q: np.ndarray, d: np.ndarray) -> tuple[float, float]:
    pred, truth = net.colliding(q), d < 0.0
    return float(np.sum(pred & truth) / truth.sum()), float(np.mean(pred == truth))


def test_every_step_runs_and_the_outputs_load_through_arm(derived):
    """The four steps run; DIR/arm.toml names the derived files, and model.arm = DIR/arm.toml loads the network
    (eq. 34's term on), the plant spheres (the obstacle cost) and the base spheres (the self-distance brake)."""
    from robot_side.self_guard import SelfClearance
    from shared.arms import build_arm
    from shared.config import load_config
    from solver_side.arm_inputs import arm_network, arm_spheres

    out, report, lines = derived
    assert [rec["status"] for rec in report["steps"].values()] == ["done"] * 4
    assert [line.split(" ")[0] for line in lines if line.startswith("[") and "..." not in line] == \
        ["[1/4]", "[2/4]", "[3/4]", "[4/4]"]
    af = load_arm_file(out / "arm.toml")
    assert af.name == "xarm7" and af.start_q == tuple(load_arm_file(XARM7).start_q)
    assert af.derived_path("self_collision") == out / NETWORK
    assert af.derived_path("link_spheres_plant") == out / PLANT_SPHERES == af.derived_path("link_spheres")
    assert af.derived_path("base_spheres_plant") == out / BASE_SPHERES
    cfg = load_config(overrides=[f'model.arm="{out / "arm.toml"}"'])
    assert cfg.model.robot == "xarm7" and cfg.cost.self_collision.enabled
    assert arms["xarm7"].notes() == []
    net = arm_network(cfg)
    assert net.metrics["arm"] == "xarm7" and net.w1.shape == (7, 128) and net.w2.shape == (128, 2)
    spheres = arm_spheres(cfg)
    assert spheres is not None and len(spheres.radius) == report["steps"]["link spheres"]["files"][
        PLANT_SPHERES]["spheres"]
    guard = SelfClearance.from_config(cfg, build_arm(cfg.model))
    assert guard is not None and 0 in guard.joint  # the base's spheres are in
    assert any("loopback_sim.py" in c and str(out / "arm.toml") in c for c in report["try"])
    assert any(c.startswith("simppi-bench-goals --arm") for c in report["try"])
    assert (out / "report.txt").read_text().count("\n") > 5


def test_the_network_file_is_what_the_solver_loads(derived):
    """The saved file holds exactly SelfCollisionNet's arrays (what shared.self_collision and the eq. 34 kernel
    read) and its record of held-out recall and accuracy."""
    out, report, _ = derived
    with np.load(out / NETWORK, allow_pickle=False) as f:
        assert sorted(f.files) == ["b1", "b2", "metrics", "q_half", "q_mid", "threshold", "w1", "w2"]
    net = SelfCollisionNet.load(out / NETWORK)
    rec = report["steps"]["self-collision network"]
    assert net.metrics["held_out_uniform"] == rec["held_out_uniform"]
    assert 0.0 < net.threshold < 1.0 and net.metrics["trainer"].startswith("numpy")


def test_the_numpy_trainer_clears_the_bar_on_exact_labels_and_an_untrained_network_does_not(derived, fresh_labels):
    """Against exact self-distances of configurations no step drew, the trained network's recall and accuracy
    clear the bar; the same network before training, its threshold set for recall the same way, does not."""
    out, _, _ = derived
    q, d = fresh_labels
    recall, accuracy = recall_accuracy(SelfCollisionNet.load(out / NETWORK), q, d)
    assert recall >= RECALL_BAR and accuracy >= ACCURACY_BAR, (recall, accuracy)
    arm = UrdfArm(arm_file=load_arm_file(XARM7))
    raw = cn.untrained_network(7, 128, arm.limits.lower_rad, arm.limits.upper_rad, seed=0)
    calibrated = cn.calibrate(raw, q[:1000], d[:1000] < 0.0, 0.993)
    recall0, accuracy0 = recall_accuracy(calibrated, q[1000:], d[1000:])
    assert not (recall0 >= RECALL_BAR and accuracy0 >= ACCURACY_BAR), (recall0, accuracy0)


def test_the_loss_gradient_matches_central_differences():
    """train_numpy's gradient of the weighted cross-entropy equals central differences of the loss."""
    rng = np.random.default_rng(3)
    params = [rng.normal(size=(4, 6)), rng.normal(size=6), rng.normal(size=(6, 2)), rng.normal(size=2)]
    x, y = rng.normal(size=(20, 4)), rng.integers(0, 2, 20)
    weight = np.array([1.0, 3.0])
    _, grads = cn.loss_and_gradient(params, x, y, weight)
    for p, g in zip(params, grads, strict=True):
        for idx in np.ndindex(p.shape):
            old = p[idx]
            p[idx] = old + 1e-6
            up = cn.loss_and_gradient(params, x, y, weight)[0]
            p[idx] = old - 1e-6
            down = cn.loss_and_gradient(params, x, y, weight)[0]
            p[idx] = old
            assert g[idx] == pytest.approx((up - down) / 2e-6, abs=1e-6)


def test_the_spheres_cover_every_mesh_vertex_where_pinocchio_places_it(derived):
    """At q = 0 and four random q, every vertex of every moving link's collision mesh (link6's open one included),
    placed by Pinocchio's geometry placements, lies within 1 um of the plant file's spheres placed by
    world_spheres; without one of link 2's spheres some vertex lies outside."""
    import pinocchio as pin

    from shared.link_spheres import load_link_spheres, world_spheres

    out, _, _ = derived
    af = load_arm_file(out / "arm.toml")
    arm = UrdfArm(arm_file=af)
    pm = arm.pinocchio_model()
    spheres = load_link_spheres("xarm7", path=out / PLANT_SPHERES, model=pm)
    gm = pin.buildGeomFromUrdfString(pm, arm.urdf, pin.GeometryType.COLLISION)
    gd, data = gm.createData(), pm.createData()
    rng = np.random.default_rng(5)
    qs = [np.zeros(7)] + [rng.uniform(arm.limits.lower_rad, arm.limits.upper_rad) for _ in range(4)]

    def worst(sp) -> float:
        out_m = 0.0
        for q in qs:
            centres, radii = world_spheres(sp, pm, data, q)
            pin.updateGeometryPlacements(pm, data, gm, gd, q)
            for i, g in enumerate(gm.geometryObjects):
                if pm.frames[g.parentFrame].parentJoint == 0:
                    continue
                m = gd.oMg[i]
                v = np.asarray(g.geometry.vertices()) @ np.asarray(m.rotation).T + np.asarray(m.translation)
                gap = np.linalg.norm(v[:, None] - centres[None], axis=-1) - radii[None]
                out_m = max(out_m, float(gap.min(axis=1).max()))
        return out_m

    assert worst(spheres) <= 1e-6  # the hulls are MuJoCo's (float32 vertices): on them to ~1e-9 m
    links = dict(spheres.links)
    links["link2"] = links["link2"][1:]
    assert worst(spheres._replace(links=links)) > 1e-3


def test_an_open_mesh_is_fitted_by_its_convex_hull():
    """The xArm 7's link6 mesh is not closed (check_closed refuses it); collision_parts replaces it by its convex
    hull, closed, outward, holding every vertex of the mesh."""
    import coal
    import pinocchio as pin

    from harness.sphere_fit.meshes import Mesh, check_closed, collision_parts, convex_planes
    from shared.errors import ModelError
    from shared.link_spheres import arm_file_spec

    af = load_arm_file(XARM7)
    spec = arm_file_spec(af)
    urdf, dirs = spec.collision_urdf()
    pm = spec.model()
    gm = pin.buildGeomFromUrdf(pm, str(urdf), pin.GeometryType.COLLISION, package_dirs=dirs)
    g = next(g for g in gm.geometryObjects if g.name == "link6_0")
    assert isinstance(g.geometry, coal.BVHModelBase)
    raw = np.asarray(g.geometry.vertices(), dtype=np.float64)
    tris = np.array([[g.geometry.tri_indices(i)[j] for j in range(3)] for i in range(g.geometry.num_tris)])
    with pytest.raises(ModelError, match="not closed"):
        check_closed(Mesh(raw, tris), "link6_0")
    hulls: list[str] = []
    parts = collision_parts(spec, hulls=hulls)
    assert hulls == ["link6_0"]
    (hull,) = parts["link6"]
    check_closed(hull, "hull")
    planes = convex_planes(hull)
    assert planes is not None
    frame = pm.frames[g.parentFrame]
    link_M_geom = frame.placement.inverse() * g.placement
    v = raw @ np.asarray(link_M_geom.rotation).T + np.asarray(link_M_geom.translation)
    normal, offset = planes
    assert np.max(v @ normal.T - offset[None]) <= 1e-6


def test_a_second_run_skips_every_step_and_force_redoes_them(derived, tmp_path):
    """Re-running into the same folder skips steps 2-4 (inputs and outputs unchanged) and leaves the files as
    they were; a changed setting redoes its step only, as does an output changed by hand; --force redoes all."""
    import shutil

    out, first, _ = derived
    work = tmp_path / "again"
    shutil.copytree(out, work)
    report = json.loads((work / REPORT_JSON).read_text())
    before = {p.name: p.read_bytes() for p in work.iterdir()}
    again = setup_arm(XARM7, work, TINY, log=lambda line: None)
    assert [rec["status"] for rec in again["steps"].values()] == ["done"] + ["skipped (current)"] * 3
    assert {n: (work / n).read_bytes() for n in (NETWORK, PLANT_SPHERES, BASE_SPHERES, "arm.toml")} == \
        {n: before[n] for n in (NETWORK, PLANT_SPHERES, BASE_SPHERES, "arm.toml")}
    assert report["steps"]["self-collision network"]["inputs"] == first["steps"]["self-collision network"]["inputs"]
    changed = TINY._replace(net=TINY.net._replace(epochs=5))
    third = setup_arm(XARM7, work, changed, log=lambda line: None)
    assert [rec["status"] for rec in third["steps"].values()] == ["done", "skipped (current)", "done",
                                                                  "skipped (current)"]
    (work / NETWORK).write_bytes(b"not a network")  # an output changed by hand: its step is redone
    fourth = setup_arm(XARM7, work, changed, log=lambda line: None)
    assert [rec["status"] for rec in fourth["steps"].values()] == ["done", "skipped (current)", "done",
                                                                   "skipped (current)"]
    SelfCollisionNet.load(work / NETWORK)
    cheap = changed.spheres._replace(max_spheres=1, spacing_mm=20.0, measure_samples=2000)
    forced = setup_arm(XARM7, work, changed._replace(force=True, spheres=cheap), log=lambda line: None)
    assert [rec["status"] for rec in forced["steps"].values()] == ["done"] * 4


def test_a_missing_start_pose_is_searched(tmp_path):
    """An arm file without start_q gets a searched one: inside the limits, collision-free by the clearance."""
    text = "\n".join(line for line in XARM7.read_text().splitlines() if not line.startswith("start_q"))
    text = text.replace('urdf = "', 'name = "xarm7_nostart"\nurdf = "', 1)
    path = tmp_path / "nostart.toml"
    path.write_text(text)
    settings = TINY._replace(start=StartSettings(samples=300))
    from harness.arm_setup import pipeline

    ctx = pipeline.Context(path, tmp_path / "out", settings, lambda line: None)
    pipeline.step_check(ctx)
    rec = pipeline.step_start_pose(ctx)
    assert rec["how"].startswith("searched") and rec["clearance_m"] >= 0.01
    arm = UrdfArm(arm_file=ctx.af)
    q = np.array(rec["start_q"])
    assert np.all(q >= arm.limits.lower_rad) and np.all(q <= arm.limits.upper_rad)
    assert CollisionChecker(arm).distance(q) == pytest.approx(rec["clearance_m"])


def _bad(tmp_path: Path, edit) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(edit(XARM7.read_text()))
    return path


@pytest.mark.parametrize("what, edit, words", [
    ("no frame", lambda t: t.replace('frame = "link_eef"', ""), ["step 1/4 (check)", "invalid frame"]),
    ("an unknown frame", lambda t: t.replace('frame = "link_eef"', 'frame = "hand"'),
     ["step 1/4 (check)", "invalid frame = 'hand'"]),
    ("a start pose outside the limits", lambda t: t.replace("start_q = [0.0, -0.3", "start_q = [0.0, -9.3"),
     ["step 1/4 (check)", "invalid start_q"]),
    ("a start pose in collision", lambda t: t.replace("start_q = [0.0, -0.3, 0.0, 0.8, 0.0, 1.1, 0.0]",
                                                      "start_q = [0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0]"),
     ["step 2/4 (start pose)", "invalid start_q", "self-distance"]),
    ("a shipped arm's name", lambda t: 'name = "ur5"\n' + t, ["step 1/4 (check)", "invalid name = 'ur5'"]),
])
def test_a_broken_arm_file_fails_in_one_line_naming_the_field(tmp_path, capsys, what, edit, words):
    """simppi-arm refuses a broken arm file at the step that finds it: exit 2, one line naming the field."""
    argv = [str(_bad(tmp_path, edit)), "--out", str(tmp_path / "out"), "--workers", "1", "--start-samples", "50"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("error: simppi-arm step"), err
    for w in words:
        assert w in err, (what, err)


def test_the_output_folder_is_never_the_package(tmp_path):
    """--out inside the installed package is refused before anything is written."""
    with pytest.raises(StepFailed, match="not inside the installed package"):
        setup_arm(XARM7, ROOT / "shared" / "data" / "mine", TINY, log=lambda line: None)
    assert not (ROOT / "shared" / "data" / "mine").exists()


def test_cylinders_and_a_frame_named_twice_are_handled():
    """The Z1's collision shapes are cylinders (each becomes the closed prism that contains it) and meshes; its
    gripperStator names a link and a joint, and the link's frame is the one taken."""
    import pinocchio as pin

    from harness.sphere_fit.meshes import check_closed, collision_parts, primitive_meshes
    from shared.arms.base import frame_index
    from shared.link_spheres import arm_file_spec

    spec = arm_file_spec(load_arm_file(ROOT / "docs" / "arm_files" / "z1.toml"))
    hulls: list[str] = []
    parts = collision_parts(spec, include_base=True, hulls=hulls)
    assert hulls == ["gripperStator_0"] and len(parts["link02"]) == 3
    for meshes in parts.values():
        for m in meshes:
            check_closed(m, "part")
    model = spec.model()
    assert model.frames[frame_index(model, "gripperStator")].type == pin.FrameType.BODY
    assert set(primitive_meshes(spec, include_base=True)) == set(parts)


def test_eq35s_reference_is_the_arms_own_manipulability_scale(derived):
    """The written arm file sets cost.manipulability.reference to the arm's manipulability at the quantile where
    the FR3 has its 0.03 (and mppi.goal_ik.mani_ref in the FR3's ratio); the same rule gives the FR3 its 0.03 to
    within sampling, and the Z1 (a small arm: 0.03 is above its 0.95 quantile) a reference several times smaller."""
    from harness.arm_setup.pipeline import MANIPULABILITY_QUANTILE, manipulability_reference
    from harness.random_goals import goal_min_manipulability
    from shared.config import load_config
    from shared.arms.fr3 import FR3

    out, report, lines = derived
    xarm = UrdfArm(arm_file=load_arm_file(XARM7))
    reference = manipulability_reference(xarm)
    cfg = load_config(overrides=[f'model.arm="{out / "arm.toml"}"'])
    assert cfg.cost.manipulability.reference == reference == report["manipulability"]["reference"]
    assert cfg.mppi.goal_ik.mani_ref == pytest.approx(reference * 0.05 / 0.03, rel=1e-2)
    assert goal_min_manipulability(cfg) == pytest.approx(reference * 0.05 / 0.03)
    assert any(line.startswith("eq. 35's scale") for line in lines)
    assert manipulability_reference(FR3()) == pytest.approx(0.03, rel=0.1)
    z1 = manipulability_reference(UrdfArm(arm_file=load_arm_file(ROOT / "docs" / "arm_files" / "z1.toml")))
    assert z1 < 0.3 * 0.03 and 0 < MANIPULABILITY_QUANTILE < 1


def test_simppi_scenario_runs_a_scene_file_on_the_derived_arm(derived, tmp_path):
    """``simppi-scenario SCENE --arm DIR/arm.toml`` runs docs/arm_files/scenes' xArm 7 scene on the arm of that file
    (20 ms of it here): its goal is that arm's start pose turned, its clearance the derived spheres'."""
    from harness.scenarios.runner import main as scenario_main

    out, _, _ = derived
    scene = ROOT / "docs" / "arm_files" / "scenes" / "xarm7_obstacle_box.toml"
    result = tmp_path / "r.json"
    scenario_main([str(scene), "--arm", str(out / "arm.toml"), "--device", "cpu", "--duration", "0.02", "--json",
                   str(result)])
    r = json.loads(result.read_text())
    assert r["scenario"] == "xarm7_obstacle_box" and r["summary"]["robot"]["ticks"] == 20
    clearance = next(c for c in r["checks"] if c["name"].startswith("link spheres clear"))
    assert clearance["passed"], clearance
