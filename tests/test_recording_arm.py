"""The arm in a recording (schema 5): /robot_description, /tf and /joint_states let Foxglove's 3D panel draw the
moving arm; the transforms agree with Pinocchio's kinematics; a recorded tick renders offscreen, and the arm's
pixels move between two ticks of different joint states."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np
import pytest

from robot_side.arm_scene import WORLD_FRAME, ArmScene
from robot_side.recording import Recorder, read_recording
from robot_side.tick_record import TickLayout
from shared.arms import arm_description, process_arms

ROOT = Path(__file__).resolve().parents[1]
START = {"fr3": (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785), "ur5": (0.0, -1.2, 1.3, -1.6, -1.57, 0.0)}
SWING_RAD = 0.9  # joint 1 turns by this from tick SWING_AT on
SWING_AT = 100


def record(path: Path, robot: str, ticks: int = 200) -> np.ndarray:
    """A recording of ``robot`` at rest in START, joint 1 turned by SWING_RAD from tick SWING_AT; returns the rows."""
    layout = TickLayout(arm_description(robot).dof)
    c = layout.slices
    rows = np.zeros((ticks, layout.width))
    rows[:, c["t_s"]] = (np.arange(ticks) * 1e-3)[:, None]
    rows[:, c["q"]] = START[robot]
    rows[SWING_AT:, c["q"].start] += SWING_RAD
    rows[:, c["dq"]] = np.linspace(-1, 1, layout.dof)
    rows[:, c["tau"]] = np.arange(layout.dof)
    rows[:, c["goal_pos"]] = [0.5, 0.1, 0.5]
    rows[:, c["goal_quat_wxyz"]] = [0.0, 1.0, 0.0, 0.0]
    rec = Recorder(path, metadata={"robot": robot}, layout=layout, arm=robot)
    for row in rows:
        rec.push(row)
    rec.close({})
    return rows


def decoded(path: Path, topic: str) -> list:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with path.open("rb") as f:
        return [(m.log_time, msg) for _, _, m, msg in make_reader(f, decoder_factories=[DecoderFactory()])
                .iter_decoded_messages(topics=[topic])]


def channels(path: Path) -> dict:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        s = make_reader(f).get_summary()
    return {c.topic: (s.schemas[c.schema_id].name, s.schemas[c.schema_id].encoding, c.message_encoding,
                      s.statistics.channel_message_counts.get(c.id, 0)) for c in s.channels.values()}


@pytest.mark.parametrize("robot", process_arms())
def test_the_recording_carries_the_arm_for_foxgloves_3d_panel(tmp_path, robot):
    """The file's channels and schemas: the URDF once (parseable, the model's joints, meshes that resolve here),
    joint states named as the model's joints, a transform for every link in a tree rooted at world, every
    pose_every ticks; the old channels are still there and read back."""
    path = tmp_path / "run.mcap"
    rows = record(path, robot)
    ch = channels(path)
    assert ch["/robot_description"] == ("std_msgs/msg/String", "jsonschema", "json", 1)
    assert ch["/tf"] == ("foxglove.FrameTransforms", "protobuf", "protobuf", 20)  # 200 ticks, every 10th
    assert ch["/joint_states"] == ("foxglove.JointStates", "protobuf", "protobuf", 20)
    for topic in ("/simppi/tick", "/simppi/ee_pose", "/simppi/goal_pose", "/simppi/world", "/simppi/summary"):
        assert topic in ch, topic
    assert len(read_recording(path)["ticks"]["q"]) == len(rows)

    from mcap.reader import make_reader

    with path.open("rb") as f:
        urdf = json.loads(next(m for _, _, m in make_reader(f).iter_messages(topics=["/robot_description"])).data)
    root = ET.fromstring(urdf["data"])
    model = arm_description(robot).model()
    urdf_joints = [j.get("name") for j in root.findall("joint") if j.get("type") != "fixed"]
    assert tuple(urdf_joints) == tuple(model.joints)
    links = {link.get("name") for link in root.iter("link")}
    meshes = [m.get("filename") for m in root.iter("mesh")]
    assert meshes and all(Path(unquote(urlparse(u).path)).is_file() for u in meshes), meshes  # file:// URIs here
    assert sum(1 for _ in root.iter("visual")) >= len(model.joints)  # the meshes the 3D panel draws

    import pinocchio as pin

    pm = pin.buildModelFromXML(urdf["data"])  # the description parses, with the model's kinematics
    assert tuple(pm.names[1:]) == tuple(model.joints)

    states = decoded(path, "/joint_states")
    tfs = decoded(path, "/tf")
    c = TickLayout(len(model.joints)).slices
    for i, (t_ns, msg) in enumerate(states):
        assert [j.name for j in msg.joints] == list(model.joints)
        np.testing.assert_array_equal([j.position for j in msg.joints], rows[10 * i, c["q"]])
        np.testing.assert_array_equal([j.velocity for j in msg.joints], rows[10 * i, c["dq"]])
        np.testing.assert_array_equal([j.effort for j in msg.joints], rows[10 * i, c["tau"]])
        assert t_ns == tfs[i][0]
    for _, msg in tfs:
        parents = {t.child_frame_id: t.parent_frame_id for t in msg.transforms}
        assert set(parents) == links - {WORLD_FRAME}  # every link, once (the UR5's URDF calls its root world)
        for frame in parents:  # each reaches the root
            for _ in range(len(parents) + 1):
                frame = parents.get(frame, frame)
            assert frame == WORLD_FRAME


def compose(transforms, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """The pose of ``frame`` in the root, composed along the recorded tree: (position, rotation matrix)."""
    import mujoco

    edges = {t.child_frame_id: t for t in transforms}
    pos, rot = np.zeros(3), np.eye(3)
    while frame in edges:
        t = edges[frame]
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, [t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z])
        r = r.reshape(3, 3)
        pos = r @ pos + [t.translation.x, t.translation.y, t.translation.z]
        rot = r @ rot
        frame = t.parent_frame_id
    return pos, rot


@pytest.mark.parametrize("robot", process_arms())
def test_the_recorded_transforms_place_every_link_where_pinocchio_does(tmp_path, robot):
    """Each link's pose composed along /tf equals Pinocchio's forward kinematics of the tick's q (independent of
    the MuJoCo kinematics the writer used), to 1e-9 m and 1e-9 in the rotation."""
    import pinocchio as pin

    path = tmp_path / "run.mcap"
    rows = record(path, robot)
    model = arm_description(robot).model()
    pm = model.pinocchio_model()
    data = pm.createData()
    q_col = TickLayout(len(model.joints)).slices["q"]
    for i, (_, msg) in enumerate(decoded(path, "/tf")):
        pin.framesForwardKinematics(pm, data, rows[10 * i, q_col])
        for t in msg.transforms:
            link = t.child_frame_id
            if not pm.existFrame(link):
                continue
            pos, rot = compose(msg.transforms, link)
            placement = data.oMf[pm.getFrameId(link)]
            np.testing.assert_allclose(pos, placement.translation, atol=1e-9, err_msg=link)
            np.testing.assert_allclose(rot, placement.rotation, atol=1e-9, err_msg=link)


def test_an_arm_of_other_joints_than_the_ticks_is_refused(tmp_path):
    """A recorder for the FR3 (7 joints) refuses a 6-joint tick layout, before its writer starts."""
    from robot_side.recording import RecordingError

    with pytest.raises(RecordingError, match="fr3"):
        Recorder(tmp_path / "run.mcap", layout=TickLayout(6), arm="fr3")


def test_the_scene_lists_every_link_once():
    """ArmScene's links are the URDF's, each the child of exactly one transform."""
    scene = ArmScene("fr3")
    assert {t.child for t in scene.transforms(np.zeros(7))} == set(scene.links)
    assert {link.get("name") for link in ET.fromstring(scene.urdf).iter("link")} == set(scene.links)


@pytest.fixture(scope="module")
def gl_backend():
    from robot_side.arm_render import offscreen_backend

    backend, why = offscreen_backend()
    if backend is None:
        pytest.skip(why)
    return backend


def test_a_recorded_tick_renders_headless_and_the_arm_moves(tmp_path, gl_backend):
    """Rendered offscreen (robot_side.arm_render, no display), a recorded tick is a picture, not a blank, and the
    arm's pixels move between two ticks whose joint 1 differs by 0.9 rad, while the goal's frame stays put."""
    path = tmp_path / "run.mcap"
    record(path, "fr3")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(PYTHONPATH=str(ROOT), MUJOCO_GL=gl_backend, PYOPENGL_PLATFORM=gl_backend)
    proc = subprocess.run([sys.executable, "-m", "robot_side.arm_render", str(path), "--tick", "0", "--tick",
                           str(SWING_AT + 50), "--out", str(tmp_path), "--size", "240", "180"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    import matplotlib.image

    a, b = (matplotlib.image.imread(tmp_path / f"tick_{k}.png")[..., :3] for k in (0, SWING_AT + 50))
    assert a.shape == (180, 240, 3)
    for img in (a, b):  # the background, the floor and a lit arm: many shades, not one colour
        assert img.std() > 0.05 and len(np.unique((img * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 200
    # The arm is the light grey of ARM_RGBA under the lights: pixels neither sky-blue nor the dark floor.
    arm_a, arm_b = (arm_pixels(img) for img in (a, b))
    assert arm_a.sum() > 500 and arm_b.sum() > 500, (arm_a.sum(), arm_b.sum())
    moved = (arm_a ^ arm_b).sum()  # arm pixels in one picture and not the other
    assert moved > 300 and moved > 0.2 * max(arm_a.sum(), arm_b.sum()), (moved, arm_a.sum(), arm_b.sum())
    goal = [(img[..., 0] > 0.5) & (img[..., 1:] < 0.35).all(axis=-1) for img in (a, b)]  # the goal's red axis
    assert goal[0].sum() > 5 and (goal[0] & goal[1]).sum() >= 0.5 * goal[0].sum(), [g.sum() for g in goal]


def arm_pixels(img: np.ndarray) -> np.ndarray:
    """Pixels of a near-neutral grey brighter than the floor and less blue than the sky."""
    grey = np.ptp(img, axis=-1) < 0.06
    return grey & (img.mean(axis=-1) > 0.35) & (img[..., 2] - img[..., 0] < 0.05)


def test_loopback_view_without_a_display_says_so_in_one_line_and_runs(tmp_path):
    """scripts/loopback_sim.py --view on a host without a display prints one line naming why and runs without the
    viewer (headless CI does not break); its --record names the arm, so the file has the arm's channels."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = str(ROOT)
    record_path = tmp_path / "run.mcap"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "loopback_sim.py"), "--view", "--device", "cpu",
                           "--mode", "lockstep", "--duration", "0.05", "--record", str(record_path)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "--view" in ln]
    assert len(lines) == 1 and "needs a display" in lines[0] and "running without the viewer" in lines[0], lines
    ch = channels(record_path)
    assert ch["/robot_description"][3] == 1 and ch["/tf"][3] == ch["/joint_states"][3] == 5  # 50 ticks
    assert read_recording(record_path)["metadata"]["robot"] == "fr3"
