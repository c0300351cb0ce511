"""The arm drawn offscreen with MuJoCo's Renderer, no display needed: a recorded tick as a picture.

``python -m robot_side.arm_render run.mcap --tick 0 --tick -1 --out pictures/`` writes one PNG per tick: the arm's
model (its collision shapes, as the plant simulates them) at the tick's q, the goal in force as a frame (red, green,
blue axes) and the obstacles of the recording's last /simppi/world update up to then.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it first makes a context, and a backend that failed cannot be
swapped in the same process: without a display ``egl`` (a GPU's, or Mesa's software EGL) or ``osmesa`` works.
:func:`offscreen_backend` tries each in a subprocess and names the first that draws; this module's command line sets
it itself when ``MUJOCO_GL`` is unset.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

BACKENDS = ("egl", "osmesa")
AXIS_LENGTH_M = 0.12  # the goal frame's axes
AXIS_RADIUS_M = 0.006
ARM_RGBA = (0.82, 0.84, 0.88, 1.0)
OBSTACLE_RGBA = (0.95, 0.45, 0.1, 0.75)
_PROBE = ("import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"0.1\"/></worldbody>"
          "</mujoco>'); d = mujoco.MjData(m); r = mujoco.Renderer(m, 8, 8); r.update_scene(d); r.render()")


def offscreen_backend(timeout_s: float = 60.0) -> tuple[str | None, str]:
    """(the first MUJOCO_GL backend of BACKENDS, or MUJOCO_GL itself when set, that renders here; or None, why
    none does)."""
    tried = []
    for backend in ([os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else []) + list(BACKENDS):
        env = {**os.environ, "MUJOCO_GL": backend}
        if backend in ("egl", "osmesa"):
            env["PYOPENGL_PLATFORM"] = backend
        try:
            proc = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
                                  timeout=timeout_s)
        except subprocess.TimeoutExpired:
            tried.append(f"{backend}: no answer in {timeout_s:.0f} s")
            continue
        if proc.returncode == 0:
            return backend, f"MUJOCO_GL={backend} renders"
        last = (proc.stderr.strip().splitlines() or ["exit code %d" % proc.returncode])[-1]
        tried.append(f"{backend}: {last[:160]}")
    return None, "no offscreen OpenGL for MuJoCo here (" + "; ".join(tried) + ")"


def use_offscreen_backend() -> str | None:
    """MUJOCO_GL (and PyOpenGL's platform) set to a working offscreen backend (:func:`offscreen_backend`) unless
    MUJOCO_GL is set already; the reason when none works, else None."""
    if os.environ.get("MUJOCO_GL"):
        return None
    backend, why = offscreen_backend()
    if backend is None:
        return why
    os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = backend
    return None


class ArmPicture:
    """Draws the arm ``robot`` (a shared.arms name) offscreen, ``width`` x ``height`` pixels, from a fixed camera
    looking at ``lookat`` [m] from ``distance`` [m], ``azimuth`` and ``elevation`` [deg]."""

    def __init__(self, robot: str = "fr3", limits: str = "", width: int = 480, height: int = 360,
                 lookat=(0.3, 0.0, 0.4), distance: float = 1.7, azimuth: float = 140.0,
                 elevation: float = -18.0) -> None:
        import mujoco

        from shared.arms import arm_description

        arm = arm_description(robot).model(limit_set=limits)
        spec = arm.mujoco_spec()
        spec.compiler.discardvisual = False  # the URDF's compiler would drop the floor (a geom that never collides)
        for geom in spec.geoms:
            geom.rgba = list(ARM_RGBA)
        spec.add_texture(name="floor", type=mujoco.mjtTexture.mjTEXTURE_2D,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=256, height=256,
                         rgb1=[0.30, 0.33, 0.37], rgb2=[0.24, 0.27, 0.30])
        spec.add_material(name="floor", texrepeat=[6, 6], textures=["", "floor"])
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1.5, 1.5, 0.05], material="floor",
                                contype=0, conaffinity=0)
        spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, width=64, height=64,
                         rgb1=[0.92, 0.94, 0.97], rgb2=[0.62, 0.68, 0.75])
        spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
        spec.visual.headlight.diffuse = [0.55, 0.55, 0.55]
        spec.worldbody.add_light(pos=[0.5, -0.5, 2.5], dir=[-0.2, 0.2, -1.0], diffuse=[0.7, 0.7, 0.7])
        spec.visual.global_.offwidth = max(width, spec.visual.global_.offwidth)
        spec.visual.global_.offheight = max(height, spec.visual.global_.offheight)
        self._mj = mujoco
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.joints = tuple(arm.joints)
        self._qadr = np.array([self.model.joint(j).qposadr[0] for j in self.joints])
        self.renderer = mujoco.Renderer(self.model, height, width)
        self.camera = mujoco.MjvCamera()
        self.camera.lookat[:] = lookat
        self.camera.distance, self.camera.azimuth, self.camera.elevation = distance, azimuth, elevation

    def render(self, q, goal_pos=None, goal_quat_wxyz=None, scene: dict | None = None) -> np.ndarray:
        """The picture (height, width, 3) uint8 of the arm at ``q`` [rad], the goal frame if given, and the
        obstacles of ``scene`` (a foxglove.SceneUpdate dict, as /simppi/world holds)."""
        mj = self._mj
        self.data.qpos[self._qadr] = q
        mj.mj_kinematics(self.model, self.data)
        self.renderer.update_scene(self.data, self.camera)
        if goal_pos is not None:
            rot = np.zeros(9)
            mj.mju_quat2Mat(rot, np.asarray(goal_quat_wxyz, dtype=float))
            pos = np.asarray(goal_pos, dtype=float)
            for axis, rgba in enumerate(((1, 0, 0, 1), (0, 0.8, 0, 1), (0, 0, 1, 1))):
                geom = self._add_geom(mj.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3), rgba)
                mj.mjv_connector(geom, mj.mjtGeom.mjGEOM_CAPSULE, AXIS_RADIUS_M, pos,
                                 pos + AXIS_LENGTH_M * rot.reshape(3, 3)[:, axis])
        for entity in (scene or {}).get("entities", []):
            for kind, geom_type in (("spheres", mj.mjtGeom.mjGEOM_SPHERE), ("cubes", mj.mjtGeom.mjGEOM_BOX),
                                    ("cylinders", mj.mjtGeom.mjGEOM_CYLINDER)):
                for prim in entity.get(kind, []):
                    p, o, s = prim["pose"]["position"], prim["pose"]["orientation"], prim["size"]
                    mat = np.zeros(9)
                    mj.mju_quat2Mat(mat, np.array([o["w"], o["x"], o["y"], o["z"]], dtype=float))
                    half = np.array([s["x"], s["y"], s["z"]], dtype=float) / 2
                    size = half if kind == "cubes" else np.array([half[0], half[2], 0.0])
                    self._add_geom(geom_type, size, np.array([p["x"], p["y"], p["z"]], dtype=float),
                                   mat.reshape(3, 3), OBSTACLE_RGBA)
        return self.renderer.render().copy()

    def _add_geom(self, geom_type, size, pos, mat, rgba):
        scn = self.renderer.scene
        if scn.ngeom >= scn.maxgeom:
            raise RuntimeError(f"the picture's scene is full ({scn.maxgeom} geoms)")
        geom = scn.geoms[scn.ngeom]
        self._mj.mjv_initGeom(geom, geom_type, np.asarray(size, dtype=float), pos, mat.reshape(-1),
                              np.asarray(rgba, dtype=np.float32))
        scn.ngeom += 1
        return geom

    def close(self) -> None:
        self.renderer.close()


def recorded_arm(metadata: dict) -> str:
    """The arm a recording's metadata names ("robot"; the FR3 if none), registered from its arm file ("arm_file",
    a user's arm: shared.arms.register_arm_file) when the recording names one."""
    if metadata.get("arm_file"):
        from shared.arms import register_arm_file

        return register_arm_file(metadata["arm_file"]).name
    return metadata.get("robot", "fr3")


def recorded_frames(run: dict, ticks: list[int], picture: ArmPicture | None = None) -> list[np.ndarray]:
    """Pictures of the recording ``run`` (robot_side.recording.read_recording's) at ``ticks`` (indices into its
    ticks; negative from the end): the recorded q, the goal in force and the last /simppi/world update at or
    before the tick."""
    t = run["ticks"]
    n = len(t["t_s"])
    robot = recorded_arm(run["metadata"])
    own = picture is None
    picture = picture or ArmPicture(robot)
    # Tick k's messages are stamped t0 + t_s[k]; the first world snapshot (or goal pose) is written at tick 0.
    first = run["world"] or run["goals"]
    t0_ns = first[0][0] - round(t["t_s"][0] * 1e9) if first else 0
    frames = []
    try:
        for k in ticks:
            k = k % n
            t_ns = t0_ns + round(t["t_s"][k] * 1e9)
            scene = None
            for when, update in run["world"]:
                if when <= t_ns:
                    scene = update
            frames.append(picture.render(t["q"][k], t["goal_pos"][k], t["goal_quat_wxyz"][k], scene))
    finally:
        if own:
            picture.close()
    return frames


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recording", help="an MCAP recording (simppi-robot --record)")
    p.add_argument("--tick", type=int, action="append", default=[], help="tick index (negative: from the end); "
                   "repeatable (default 0 and -1: the first and the last)")
    p.add_argument("--out", default=".", help="folder for tick_<k>.png (default .)")
    p.add_argument("--size", type=int, nargs=2, default=(480, 360), metavar=("W", "H"), help="pixels")
    a = p.parse_args(argv)
    why = use_offscreen_backend()
    if why:
        print(f"error: {why}", file=sys.stderr)
        return 2
    import matplotlib.image

    from robot_side.recording import RecordingError, read_recording

    ticks = a.tick or [0, -1]
    try:
        run = read_recording(a.recording)
    except RecordingError as exc:  # a missing or unreadable file: one line, nothing drawn
        print(f"error: {exc}", file=sys.stderr)
        return 2
    picture = ArmPicture(recorded_arm(run["metadata"]), width=a.size[0], height=a.size[1])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for k, frame in zip(ticks, recorded_frames(run, ticks, picture), strict=True):
        matplotlib.image.imsave(out / f"tick_{k}.png", frame)
        print(f"wrote {out / f'tick_{k}.png'}")
    picture.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
