"""``--view`` draws the world's obstacles (issue 15 part 4).

The viewer (robot_side.viewer.LiveView, MuJoCo's passive viewer) draws the plant's own model: the obstacles are
mocap bodies of it whose geom of the obstacle's kind is made visible. The passive viewer needs a window; what it
would draw is checked here in two ways without one, on the plant the CLI builds (robot_side.cli.make_plant):
MuJoCo's abstract scene (``mjv_updateScene``, what every MuJoCo viewer renders) holds each obstacle as a geom of
its kind, pose, size and colour and no geom of a parked slot; and an offscreen EGL rendering of that scene shows the
obstacle where it is (1.6 m from the camera: the viewer's near plane once cut it away, the slots parked far below
having set the model's extent to 160 m), in its colour, and not once it is moved away or removed.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from robot_side.cli import make_plant, parser
from robot_side.plants.mujoco_plant import OBSTACLE_RGBA
from shared.arms import build_arm
from shared.config import load_config
from shared.world import World, obstacle

BOX = {"id": 3, "kind": "box", "position": [0.45, 0.25, 0.35], "half_extents": [0.05, 0.08, 0.1],
       "quaternion": [0.9238795325112867, 0.0, 0.0, 0.3826834323650898]}
SPHERE = {"id": 7, "kind": "sphere", "position": [0.3, -0.35, 0.5], "radius": 0.06}
CAPSULE = {"id": 9, "kind": "capsule", "position": [-0.3, 0.3, 0.6], "radius": 0.04, "half_length": 0.12}


def _plant(*obstacles):
    cfg = load_config()
    model = build_arm(cfg.model)
    args = parser().parse_args(["--scene", "unused.toml"])
    plant = make_plant(args, cfg, model, world_on=True)
    plant.reset(np.asarray(cfg.robot.start_q))
    world = World([obstacle(o) for o in obstacles])
    plant.set_world(world)
    mujoco.mj_forward(plant.model, plant.data)
    return plant, world


def _scene_obstacles(plant) -> list:
    """The obstacle-slot geoms in the abstract scene that a viewer renders (category: all)."""
    m, d = plant.model, plant.data
    scn = mujoco.MjvScene(m, maxgeom=2000)
    mujoco.mjv_updateScene(m, d, mujoco.MjvOption(), None, mujoco.MjvCamera(), mujoco.mjtCatBit.mjCAT_ALL, scn)
    return [scn.geoms[i] for i in range(scn.ngeom)
            if scn.geoms[i].objtype == mujoco.mjtObj.mjOBJ_GEOM and scn.geoms[i].objid >= plant.first_obstacle_geom
            and scn.geoms[i].rgba[3] > 0]


def _rot(quat_wxyz) -> np.ndarray:
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, np.asarray(quat_wxyz, dtype=float))
    return r.reshape(3, 3)


def test_the_viewers_scene_holds_each_obstacle_with_its_kind_pose_size_and_colour():
    plant, _ = _plant(BOX, SPHERE, CAPSULE)
    geoms = _scene_obstacles(plant)
    assert len(geoms) == 3  # the 61 parked slots and the unused kinds of the three are not drawn
    by_type = {int(g.type): g for g in geoms}
    expected = ((mujoco.mjtGeom.mjGEOM_BOX, BOX, BOX["half_extents"]),
                (mujoco.mjtGeom.mjGEOM_SPHERE, SPHERE, [SPHERE["radius"]] * 3),
                (mujoco.mjtGeom.mjGEOM_CAPSULE, CAPSULE, [CAPSULE["radius"], CAPSULE["radius"],
                                                          CAPSULE["half_length"]]))
    for geom_type, ob, size in expected:
        g = by_type[int(geom_type)]
        np.testing.assert_allclose(g.pos, ob["position"], atol=1e-6)
        np.testing.assert_allclose(g.mat, _rot(ob.get("quaternion", [1.0, 0.0, 0.0, 0.0])), atol=1e-6)
        np.testing.assert_allclose(g.size, size, atol=1e-6)
        np.testing.assert_allclose(g.rgba, OBSTACLE_RGBA, atol=1e-6)


def test_the_viewers_scene_follows_a_move_and_a_removal():
    plant, world = _plant(BOX, SPHERE)
    world.move(3, 0.1, position=(0.5, -0.2, 0.3))
    world.remove(7)
    plant.set_world(world)
    mujoco.mj_forward(plant.model, plant.data)
    geoms = _scene_obstacles(plant)
    assert [int(g.type) for g in geoms] == [int(mujoco.mjtGeom.mjGEOM_BOX)]
    np.testing.assert_allclose(geoms[0].pos, (0.5, -0.2, 0.3), atol=1e-6)
    world.clear()
    plant.set_world(world)
    mujoco.mj_forward(plant.model, plant.data)
    assert _scene_obstacles(plant) == []


RENDER = """
import os
os.environ["MUJOCO_GL"] = "egl"
import mujoco, numpy as np
from tests.test_view_obstacles import _plant, BOX
plant, world = _plant(BOX)
try:
    r = mujoco.Renderer(plant.model, 240, 320)
except Exception as exc:
    print("no-egl", type(exc).__name__, exc)
    raise SystemExit(0)
box = int(plant._slot_geoms[0, 1])  # slot 0's box geom
cam = mujoco.MjvCamera()
cam.lookat[:] = BOX["position"]
cam.distance, cam.azimuth, cam.elevation = 1.6, 90.0, -25.0  # the box in front of the arm, 1.6 m away
def box_pixels():
    mujoco.mj_forward(plant.model, plant.data)
    r.enable_segmentation_rendering()
    r.update_scene(plant.data, cam)
    seg = r.render()
    mask = (seg[..., 0] == box) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
    r.disable_segmentation_rendering()
    r.update_scene(plant.data, cam)
    rgb = r.render()[mask].astype(float)
    return int(mask.sum()), (rgb.mean(axis=0) if len(rgb) else np.zeros(3))
shown, colour = box_pixels()
world.move(3, 0.1, position=(0.45, 0.25, -5.0))  # below the floor, out of the camera's view
plant.set_world(world)
moved, _ = box_pixels()
world.remove(3)
plant.set_world(world)
removed, _ = box_pixels()
print("pixels", shown, moved, removed, "colour", colour)
assert shown > 500, shown  # ~1300 at this view; 11 when the viewer's near plane cut it away
assert colour[0] > colour[1] > colour[2], colour  # the obstacle's orange, lit
assert moved == 0 and removed == 0, (moved, removed)
print("ok")
"""


def test_an_offscreen_rendering_of_the_plant_shows_the_obstacle_and_not_once_removed():
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-c", RENDER], cwd=root, env={**os.environ, "PYTHONPATH": str(root)},
                          capture_output=True, text=True, timeout=300)
    if "no-egl" in proc.stdout:
        pytest.skip(f"no EGL for offscreen rendering here: {proc.stdout.strip()[:200]}")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip().endswith("ok"), proc.stdout
