"""Arm files (shared/arms/arm_file.py): the shipped FR3 and UR5 files round-trip and build what the Python modules
built; a user's file over an example-robot-data URDF loads on both sides; a bad file is refused, naming the field,
before anything is built or moves."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from shared.arms import ARMS_DIR, SHIPPED, arms, process_arms, register_arm_file
from shared.arms.arm_file import ArmFileError, arm_file_toml, arm_notes, load_arm_file, parse_arm_file, plant_dynamics
from shared.arms.urdf_arm import UrdfArm, check_arm
from shared.config import load_config
from shared.errors import ConfigError, ModelError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "docs" / "arm_files"
Z1_URDF = "example-robot-data:z1_description/urdf/z1.urdf"
Z1 = {"urdf": Z1_URDF, "frame": "gripperStator", "lock": ["jointGripper"],
      "start_q": [0.0, 1.0, -1.2, 0.2, 0.0, 0.0]}


@pytest.fixture(autouse=True)
def _registry_as_shipped():
    """Each test's registrations end with it: the registry holds the shipped arms again."""
    yield
    for name in [n for n in arms if n not in SHIPPED]:
        del arms[name]


def z1_file(tmp_path: Path, name: str = "z1", **changes) -> Path:
    """A Z1 arm file in tmp_path with ``changes`` over Z1 (a value None drops the key)."""
    import tomli_w

    data = {**Z1, "name": name, **changes}
    path = tmp_path / f"{name}.toml"
    path.write_text(tomli_w.dumps({k: v for k, v in data.items() if v is not None}))
    return path


def z1_urdf_copy(tmp_path: Path, edit) -> str:
    """The Z1's URDF copied into tmp_path (its package:// meshes still resolve through package_dirs) after
    ``edit(text) -> text``; the path."""
    from shared.arms.arm_file import resolve_path

    src = resolve_path(Z1_URDF, tmp_path, "test", "urdf")
    out = tmp_path / "z1_edited.urdf"
    out.write_text(edit(src.read_text()))
    return str(out)


def erd_share() -> str:
    from shared.arms.arm_file import _erd_root, resolve_path

    return str(_erd_root(resolve_path(Z1_URDF, Path("."), "test", "urdf")))


@pytest.mark.parametrize("name", ["fr3", "ur5"])
def test_shipped_arm_files_round_trip(name):
    """arm_file_toml writes a file back that loads as the same ArmFile (every field, the derived paths too)."""
    af = load_arm_file(ARMS_DIR / f"{name}.toml")
    again = parse_arm_file(tomllib.loads(arm_file_toml(af)), Path(af.base_dir), "round trip")
    assert again == af
    assert again.derived_path("self_collision") == af.derived_path("self_collision") is not None


def test_a_user_arm_file_round_trips(tmp_path):
    """A user's file with every optional table round-trips too."""
    path = z1_file(tmp_path, limits={"z1": {"effort": [30.0, 60.0, 30.0, 30.0, 30.0, 30.0]}},
                   plant={"damping": 0.0, "frictionloss": [0.1] * 6}, config={"mppi": {"samples": 64}},
                   ignore_pairs=[["link00", "link02"]], derived={"self_collision": "net.npz"})
    af = load_arm_file(path)
    again = parse_arm_file(tomllib.loads(arm_file_toml(af)), Path(af.base_dir), "round trip")
    assert again == af and again.derived_path("self_collision") == tmp_path / "net.npz"


def test_fr3_and_ur5_are_their_files():
    """model.robot = "fr3" / "ur5" are the shipped files: the registry's arms are built from them, the limits, start
    pose and plant dynamics are the files' (the FR3's damping is its URDF's 0.003; the UR5 file states 0.003)."""
    for name in ("fr3", "ur5"):
        desc = arms[name]
        assert desc.arm_file == load_arm_file(ARMS_DIR / f"{name}.toml")
        cfg = load_config(overrides=[f'model.robot="{name}"'])
        assert cfg.robot.start_q == desc.arm_file.start_q
        m = desc.model().mujoco_model(damping=cfg.plant.damping, armature=cfg.plant.armature,
                                      frictionloss=cfg.plant.frictionloss)
        assert np.allclose(m.dof_damping, 0.003, rtol=0, atol=0) and not m.dof_frictionloss.any()
    fr3 = plant_dynamics(arms["fr3"].arm_file)
    assert fr3["damping"] == ((0.003,) * 7, "URDF")
    assert plant_dynamics(arms["ur5"].arm_file)["damping"] == ((0.003,) * 6, "arm file")


def test_the_plant_takes_the_urdf_dynamics_then_the_file(tmp_path):
    """A field the file leaves out is the URDF's <dynamics>; the file's [plant] wins; plant.* in the config wins over
    both. The Z1's URDF gives damping and friction on every joint."""
    af = load_arm_file(z1_file(tmp_path))
    urdf = plant_dynamics(af)
    assert urdf["damping"][1] == "URDF" and urdf["damping"][0] == (1.0, 2.0, 1.0, 1.0, 1.0, 1.0)
    assert urdf["frictionloss"][0] == (1.0, 2.0, 1.0, 1.0, 1.0, 1.0) and urdf["armature"] == ((0.0,) * 6, "default 0")
    arm = UrdfArm(arm_file=af)
    assert np.array_equal(arm.mujoco_model().dof_damping, urdf["damping"][0])
    assert np.array_equal(arm.mujoco_model(damping=0.5).dof_damping, [0.5] * 6)
    assert any("friction loss is the URDF's" in n for n in arm_notes(af))  # said at start
    stated = load_arm_file(z1_file(tmp_path, name="z1b", plant={"damping": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]}))
    assert np.allclose(UrdfArm(arm_file=stated).mujoco_model().dof_damping, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])


def test_a_user_arm_loads_on_both_sides_and_says_what_it_lacks(tmp_path, capsys):
    """model.arm = FILE registers the arm under its name: the configuration's joint count, start pose and per-joint
    vectors are its; eq. 34's term is off (no network) and both CLIs' build_config say so, and that the obstacle
    cost and the self-distance brake are off (no spheres)."""
    import argparse

    from shared.cli import build_config

    path = z1_file(tmp_path)
    cfg = load_config(overrides=[f'model.arm="{path}"'])
    assert cfg.model.robot == "z1" and cfg.model.dof == 6 and cfg.robot.start_q == tuple(Z1["start_q"])
    assert cfg.mppi.sigma == (2.0, 2.0, 2.0, 4.0, 4.0, 4.0) and not cfg.cost.self_collision.enabled
    arm = check_arm(arms["z1"].arm_file)
    assert arm.dof == 6 and arm.kinematic_chain().dof == 6 and arm.mujoco_model().nu == 6
    args = argparse.Namespace(config=None, overrides=[], arm=str(path))
    assert build_config(args, {}).model.robot == "z1"
    err = capsys.readouterr().err
    assert "eq. 34's term is off" in err and "obstacle cost is off" in err and "self-distance brake is off" in err
    from solver_side.arm_inputs import arm_spheres

    assert arm_spheres(cfg) is None  # no spheres: the term is off (and was said to be)
    with pytest.raises(ConfigError, match="model.robot"):
        load_config(overrides=[f'model.arm="{path}"', 'model.robot="ur5"'])


def test_the_shipped_examples_load():
    """docs/arm_files' examples (the recipe's) load and build every backend."""
    for path in sorted(EXAMPLES.glob("*.toml")):
        arm = check_arm(load_arm_file(path))
        assert arm.dof == {"z1": 6, "xarm7": 7}[path.stem]


def test_a_name_of_another_arm_is_refused(tmp_path):
    """A shipped arm's name, or a name registered from another file, is refused; the same file again is the same
    arm."""
    with pytest.raises(ArmFileError, match=r"invalid name = 'fr3'.*shipped arm"):
        register_arm_file(z1_file(tmp_path, name="fr3"))
    assert arms["fr3"].dof == 7
    first = register_arm_file(z1_file(tmp_path, name="z1_once"))
    assert register_arm_file(tmp_path / "z1_once.toml") is first
    (tmp_path / "other").mkdir()
    with pytest.raises(ArmFileError, match=r"invalid name = 'z1_once'.*the arm of"):
        register_arm_file(z1_file(tmp_path / "other", name="z1_once"))


def _no_limit(text: str) -> str:
    return text.replace('<limit effort="60.0" lower="0.0" upper="2.9670597283903604" velocity="3.1415"/>',
                        '<limit effort="60.0" velocity="3.1415"/>')


def _two_parents(text: str) -> str:
    return text.replace("</robot>", '<joint name="extra" type="fixed"><parent link="link00"/><child link="link03"/>'
                        "</joint></robot>")


def _dae_collision(text: str) -> str:
    return text.replace("meshes/collision/z1_GripperStator.STL", "meshes/visual/z1_GripperStator.dae")


def _missing_mesh(text: str) -> str:
    return text.replace("meshes/collision/z1_GripperStator.STL", "meshes/collision/nowhere.STL")


BAD = [
    ("missing frame", {"frame": None}, "frame"),
    ("unknown frame", {"frame": "no_such_link"}, "frame"),
    ("unknown key", {"frmae": "link06"}, "frmae"),
    ("non-serial: a movable joint off the chain", {"lock": None}, "lock"),
    ("lock an actuated joint", {"lock": ["jointGripper", "joint3"]}, "lock"),
    ("joints not the chain", {"joints": ["joint1", "joint2"]}, "joints"),
    ("start pose outside the limits", {"start_q": [0.0, -0.5, -1.2, 0.2, 0.0, 0.0]}, "start_q"),
    ("start pose of another length", {"start_q": [0.0, 1.0]}, "start_q"),
    ("limits of another length", {"limits": {"z1": {"effort": [1.0]}}}, "limits.z1.effort"),
    ("unknown limit field", {"limits": {"z1": {"torque": [1.0] * 6}}}, "limits.z1.torque"),
    ("negative damping", {"plant": {"damping": -1.0}}, "plant.damping"),
    ("unknown derived file", {"derived": {"network": "x.npz"}}, "derived.network"),
    ("bad name", {"name": "my arm"}, "name"),
]


@pytest.mark.parametrize("what,changes,field", BAD, ids=[b[0] for b in BAD])
def test_a_bad_arm_file_is_refused_naming_the_field(tmp_path, what, changes, field):
    """Each is one ArmFileError (a ConfigError: the CLIs print it as one line, exit 2) naming the field."""
    if "name" in changes:
        path = tmp_path / "bad.toml"
        import tomli_w

        path.write_text(tomli_w.dumps({**Z1, **changes}))
    else:
        path = z1_file(tmp_path, **changes)
    with pytest.raises(ArmFileError) as err:
        load_arm_file(path)
    assert err.value.field == field and f"invalid {field} = " in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ConfigError) as err:  # the same through the configuration, before any model is built
        load_config(overrides=[f'model.arm="{path}"'])
    assert err.value.field == field


URDF_EDITS = [("limits absent", _no_limit, "limits.z1.lower"), ("a link with two parents", _two_parents, "urdf"),
              ("a mesh MuJoCo does not load", _dae_collision, "urdf"), ("a mesh that is not there", _missing_mesh,
                                                                        "urdf")]


@pytest.mark.parametrize("what,edit,field", URDF_EDITS, ids=[u[0] for u in URDF_EDITS])
def test_a_bad_urdf_is_refused_naming_the_field(tmp_path, what, edit, field):
    path = z1_file(tmp_path, urdf=z1_urdf_copy(tmp_path, edit), package_dirs=[erd_share()])
    with pytest.raises(ArmFileError) as err:
        load_arm_file(path)
    assert err.value.field == field


def test_the_unedited_copy_loads(tmp_path):
    """The copy the URDF tests edit loads as it is (the refusals above are the edits')."""
    path = z1_file(tmp_path, urdf=z1_urdf_copy(tmp_path, lambda t: t), package_dirs=[erd_share()])
    assert check_arm(load_arm_file(path)).dof == 6


def test_a_mesh_that_does_not_parse_is_a_model_error(tmp_path):
    """A mesh file that exists but is no mesh: the plant's build fails with a ModelError naming the arm file."""
    bad = tmp_path / "broken.stl"
    bad.write_bytes(b"not a mesh at all")
    path = z1_file(tmp_path, urdf=z1_urdf_copy(tmp_path, lambda t: t.replace(
        "package://example-robot-data/robots/z1_description/meshes/collision/z1_GripperStator.STL", str(bad))),
                   package_dirs=[erd_share()])
    af = load_arm_file(path)
    with pytest.raises(ModelError, match="MuJoCo cannot"):
        UrdfArm(arm_file=af).mujoco_model()


def test_a_bad_arm_file_stops_the_solver_in_one_line(tmp_path):
    """simppi-solver --arm BAD exits 2 with one error line naming the field, before it prepares any kernel."""
    path = z1_file(tmp_path, start_q=[0.0, -0.5, -1.2, 0.2, 0.0, 0.0])
    proc = subprocess.run([sys.executable, "-m", "solver_side.cli", "--arm", str(path), "--device", "cpu"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    lines = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert proc.returncode == 2 and len(lines) == 1 and "invalid start_q" in lines[0], proc.stderr
    assert "kernels" not in proc.stdout + proc.stderr


def test_process_arms_is_the_registry():
    """The one list of arms tests and scripts iterate over: the registry's arms the two processes run."""
    assert process_arms() == tuple(n for n, d in arms.items() if d.processes and d.arm_file is not None
                                   and Path(d.arm_file.source).parent == ARMS_DIR) == ("fr3", "ur5")
    assert json.dumps(process_arms())  # plain names


def test_a_user_arms_recording_carries_it_and_is_drawn_again(tmp_path):
    """A recording of a user's arm names its arm file: the writer process registers the arm from it (the
    /robot_description is the Z1's, with its visuals), and a later reader (robot_side.arm_render.recorded_arm)
    registers it again from the metadata."""
    import xml.etree.ElementTree as ET

    from mcap.reader import make_reader

    from robot_side.arm_render import recorded_arm
    from robot_side.recording import Recorder, read_recording
    from robot_side.tick_record import TickLayout

    arm_path = str(z1_file(tmp_path, name="z1_recorded"))  # a name of its own: another folder's z1 is another arm
    name = register_arm_file(arm_path).name
    layout = TickLayout(6)
    rows = np.zeros((30, layout.width))
    rows[:, layout.slices["t_s"]] = (np.arange(30) * 1e-3)[:, None]
    rows[:, layout.slices["q"]] = Z1["start_q"]
    rec = Recorder(tmp_path / "run.mcap", metadata={"robot": name, "arm_file": arm_path}, layout=layout, arm=name,
                   arm_file=arm_path)
    for row in rows:
        rec.push(row)
    rec.close({})
    with (tmp_path / "run.mcap").open("rb") as f:
        urdf = json.loads(next(m for _, _, m in make_reader(f).iter_messages(topics=["/robot_description"])).data)
    root = ET.fromstring(urdf["data"])
    assert tuple(j.get("name") for j in root.findall("joint") if j.get("type") != "fixed") == arms[name].joints
    assert any(m.get("filename", "").endswith("z1_Link00.dae") for m in root.iter("mesh"))  # its visuals
    run = read_recording(tmp_path / "run.mcap")
    assert len(run["ticks"]["q"]) == 30 and recorded_arm(run["metadata"]) == name


def _massless_wrist(text: str) -> str:
    """The Z1's last link and the links fixed (or locked) to it without mass."""
    import re

    for link in ("link06", "gripperStator", "gripperMover"):
        text = re.sub(rf'(<link name="{link}">.*?<mass value=")[^"]*', r"\g<1>0.0", text, count=1, flags=re.S)
    return text


def test_a_joint_that_moves_no_mass_is_refused(tmp_path):
    """M(q) of eq. 39 needs mass past every joint: joint 6 carrying massless links is refused naming the link's
    inertials; the file's [inertials] giving one makes it load."""
    urdf = z1_urdf_copy(tmp_path, _massless_wrist)
    with pytest.raises(ArmFileError) as err:
        load_arm_file(z1_file(tmp_path, urdf=urdf, package_dirs=[erd_share()]))
    assert err.value.field == "inertials.link06"
    fixed = z1_file(tmp_path, name="z1m", urdf=urdf, package_dirs=[erd_share()],
                    inertials={"link06": {"mass": 0.3, "com": [0.0, 0.0, 0.0], "inertia": [1e-4, 0, 0, 1e-4, 0, 1e-4]}})
    assert check_arm(load_arm_file(fixed)).dof == 6


def test_the_start_pose_search_finds_a_clear_well_conditioned_pose(tmp_path):
    """scripts/arm_start_pose.py's search on a file without start_q (which load_arm_file refuses by default, naming
    start_q): a pose inside the limits with margin, collision-free by the exact distance, better conditioned than
    random poses inside the limits; written into the file, it loads."""
    import pinocchio as pin

    from shared.arms.start_pose import search_start_pose
    from shared.self_collision import CollisionChecker

    path = z1_file(tmp_path, start_q=None)
    with pytest.raises(ArmFileError) as err:
        load_arm_file(path)
    assert err.value.field == "start_q"
    af = load_arm_file(path, need_start=False)
    q, figures = search_start_pose(af, samples=300, seed=3)
    arm = UrdfArm(arm_file=af)
    lim, span = arm.limits, arm.limits.upper_rad - arm.limits.lower_rad
    assert np.all(q >= lim.lower_rad + 0.1 * span - 1e-9) and np.all(q <= lim.upper_rad - 0.1 * span + 1e-9)
    assert CollisionChecker(arm).distance(np.array(q)) >= 0.01 and figures["clearance_m"] >= 0.01
    pm = arm.pinocchio_model()
    data = pm.createData()

    def sigma(x):
        pin.computeJointJacobians(pm, data, x)
        pin.framesForwardKinematics(pm, data, x)
        return np.linalg.svd(pin.getFrameJacobian(pm, data, arm.frame_id(), pin.LOCAL_WORLD_ALIGNED),
                             compute_uv=False)[-1]

    assert sigma(np.array(q)) == pytest.approx(figures["sigma_min"])
    random = [sigma(x) for x in np.random.default_rng(0).uniform(lim.lower_rad, lim.upper_rad, (50, 6))]
    assert figures["sigma_min"] > np.percentile(random, 90)  # the best of the clear samples, not any one
    written = z1_file(tmp_path, name="z1s", start_q=list(q))
    assert load_arm_file(written).start_q == q
