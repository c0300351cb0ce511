"""``simppi-robot --view``: MuJoCo's passive viewer on the simulated arm, with the goal drawn as a frame.

The world's obstacles are geoms of the plant's own model (robot_side.plants.mujoco_plant: mocap bodies, the geom of
each obstacle's kind made visible, the unused ones transparent), so the viewer draws them where the plant has them,
with no drawing code here.

The viewer runs in its own thread (mujoco.viewer.launch_passive); the loop copies the scene into it every
``every`` ticks (about 60 Hz by default). A sync takes a lock and some time: in realtime mode it can cost deadline
misses on a small machine, which the loop counts as usual. Needs a display.
"""

from __future__ import annotations

import sys

import numpy as np

from shared.errors import SimppiError
from shared.geometry import rotation_from_quat_wxyz

AXIS_LENGTH = 0.1  # m, goal frame axes
AXIS_RADIUS = 0.004


def no_display() -> str | None:
    """Why MuJoCo's viewer cannot open here (a Linux host without DISPLAY or WAYLAND_DISPLAY), or None if it may
    (LiveView still fails, with its reason, where a display is named but does not answer)."""
    import os

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"
    return None


class LiveView:
    def __init__(self, plant, every: int = 16) -> None:
        import mujoco

        try:
            import glfw  # installed with mujoco; the viewer would exit the process if it cannot start

            if not glfw.init():
                raise SimppiError("--view needs a display for MuJoCo's viewer (GLFW could not start: no display?)")
            import mujoco.viewer

            self._handle = mujoco.viewer.launch_passive(plant.model, plant.data, show_left_ui=False,
                                                        show_right_ui=False)
        except SimppiError:
            raise
        except Exception as exc:  # GLFW/EGL failures surface as several exception types
            raise SimppiError(f"--view needs a display for MuJoCo's viewer ({type(exc).__name__}: {exc})") from exc
        self._mujoco = mujoco
        self._every = max(1, int(every))
        self._goal = None

    def tick(self, k: int, goal_pos, goal_quat) -> None:
        if k % self._every or not self._handle.is_running():
            return
        with self._handle.lock():
            if self._goal != (tuple(goal_pos), tuple(goal_quat)):
                self._draw_goal(np.asarray(goal_pos, dtype=float), rotation_from_quat_wxyz(goal_quat))
                self._goal = (tuple(goal_pos), tuple(goal_quat))
        self._handle.sync()

    def _draw_goal(self, pos: np.ndarray, rot: np.ndarray) -> None:
        mj = self._mujoco
        scn = self._handle.user_scn
        scn.ngeom = 0
        for axis, rgba in enumerate(([1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1])):
            geom = scn.geoms[scn.ngeom]
            mj.mjv_initGeom(geom, mj.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).flatten(),
                            np.asarray(rgba, dtype=np.float32))
            mj.mjv_connector(geom, mj.mjtGeom.mjGEOM_CAPSULE, AXIS_RADIUS, pos, pos + AXIS_LENGTH * rot[:, axis])
            scn.ngeom += 1

    def close(self) -> None:
        try:
            self._handle.close()
        except Exception:  # already closed by the user
            pass
