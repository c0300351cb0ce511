"""The simulated FR3: the MuJoCo model of :mod:`shared.arms.fr3`, stepped once per control period, with the world's
obstacles as mocap bodies (``obstacle_slots`` > 0), so that the arm's contacts with them are physical and counted.

Obstacles (shared.world). MuJoCo bodies must exist when the model is compiled, so the plant compiles
``obstacle_slots`` (W_MAX) mocap bodies up front, slot i named ``obstacle<i>``, each with three geoms: a sphere, a
box and a capsule (``obstacle<i>_sphere`` ...). MuJoCo's documentation (Programming > Simulation > "mjModel
changes") says which model fields may change after compilation: integer fields such as ``geom_type`` in general
not, so a slot never changes a geom's type; it enables the geom of its obstacle's kind instead. Enabling is
``geom_conaffinity`` 1 (the geom collides with the arm) or 0 (with nothing); ``geom_size`` gives the size. Both are
"safe with mj_setConst", which recomputes what derives from them (the geoms' bounding sphere ``geom_rbound`` and box
``geom_aabb``, the bodies' bounding volumes and ``body_conaffinity``, the OR over the body's geoms); without it a
grown geom is culled by its old bounds and the arm passes through it. ``mj_setConst`` works on an ``MjData`` of its
own (it overwrites qpos and the kinematics of the one it is given), and runs only when the world's revision changed
(92.7 us with 64 slots on the dev machine, scripts/bench_world.py); every tick only ``mocap_pos`` / ``mocap_quat`` of
the active slots are written.
Every geom is compiled colliding (conaffinity 1, as the documentation asks: a geom that did not collide when the
model was compiled cannot be made to) and then switched off until a slot is used. Obstacle geoms have contype 0:
they touch the arm's geoms (contype 1) but never each other. Unused slots are parked 100 m below the base.

Cost: with 64 slots one ``mj_step`` took 10.7 us against 6.6 us without (scripts/bench_world.py, BENCHMARKS.md), so
the slots exist only when a world is in use (``--scene`` or a live endpoint: robot_side.cli).
"""

from __future__ import annotations

import mujoco
import numpy as np

from robot_side.plants.base import PlantState
from shared.config import PlantConfig
from shared.errors import ConfigError
from shared.arms.fr3 import FR3
from shared.world import COL_KIND, COL_POS, COL_QUAT, COL_SIZE, KINDS, W_MAX, World

PARK_Z_M = -100.0  # unused slots wait here, 1 m apart
OBSTACLE_RGBA = (0.95, 0.45, 0.1, 0.6)  # drawn by --view (robot_side.viewer); unused geoms are transparent
_GEOM_TYPES = (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE)


def add_obstacle_slots(spec, slots: int) -> None:
    """``slots`` mocap bodies (``obstacle<i>``), each with a sphere, a box and a capsule geom, on ``spec``."""
    for i in range(slots):
        body = spec.worldbody.add_body(name=f"obstacle{i}", mocap=True, pos=[0.0, 0.0, PARK_Z_M - i])
        for kind, geom_type in zip(KINDS, _GEOM_TYPES, strict=True):
            body.add_geom(name=f"obstacle{i}_{kind}", type=geom_type, size=[0.01, 0.01, 0.01], contype=0,
                          conaffinity=1, rgba=list(OBSTACLE_RGBA))


class MujocoPlant:
    """MuJoCo FR3 with torque motors; ``apply`` steps the simulation by ``period_s``. ``obstacle_slots``: mocap
    bodies for the world's obstacles (0: none; at most W_MAX)."""

    def __init__(self, model: FR3, plant: PlantConfig, period_s: float = 0.001,
                 obstacle_slots: int = 0) -> None:
        if not 0 <= obstacle_slots <= W_MAX:
            raise ConfigError("obstacle_slots", obstacle_slots, f"0 to {W_MAX} (W_MAX)")
        spec = model.mujoco_spec(damping=plant.damping, armature=plant.armature, frictionloss=plant.frictionloss)
        arm_geoms = len(spec.geoms)
        if obstacle_slots:
            # The parked slots (PARK_Z_M, 1 m apart) would set the model's extent to ~160 m, and a viewer's near clip
            # plane is 0.01 x extent: --view would cut away everything within 1.6 m of its camera. Keep the arm's own
            # statistic (extent and centre, which also scale the viewer's camera and its drawn frames).
            arm_stat = spec.compile().stat
            spec.stat.extent, spec.stat.center = float(arm_stat.extent), arm_stat.center.copy()
            add_obstacle_slots(spec, obstacle_slots)
        self.model = spec.compile()
        steps = period_s / self.model.opt.timestep
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ConfigError("robot.period_s", period_s,
                              f"a multiple of the simulation timestep {self.model.opt.timestep} s")
        self.substeps = int(round(steps))
        self.data = mujoco.MjData(self.model)
        self.dof = self.model.nu
        self.obstacle_slots = obstacle_slots
        self.first_obstacle_geom = arm_geoms  # geoms [0, this) are the arm's, the rest the obstacles'
        m = self.model
        self._slot_geoms = np.array([[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"obstacle{i}_{kind}")
                                      for kind in KINDS] for i in range(obstacle_slots)], dtype=np.intp)
        self._slot_mocap = np.array([m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"obstacle{i}")]
                                     for i in range(obstacle_slots)], dtype=np.intp)
        if obstacle_slots and (self._slot_geoms.min() < arm_geoms or np.any(self._slot_mocap != np.arange(
                obstacle_slots))):
            raise AssertionError("obstacle slots are not the last geoms / the mocap bodies in order")
        self._geom_slot = np.full(m.ngeom, -1, dtype=np.intp)  # the obstacle slot of each geom (-1: the arm's)
        for i in range(obstacle_slots):
            self._geom_slot[self._slot_geoms[i]] = i
        self._park = np.zeros((max(obstacle_slots, 1), 3))
        self._park[:, 2] = PARK_Z_M - np.arange(max(obstacle_slots, 1))
        self._const_data = mujoco.MjData(m)  # mj_setConst's own workspace
        self._world_rev = -1  # the world revision the slots show (-1: none yet)
        self._active = 0  # slots in use
        self.world_overflow = 0  # world updates with more obstacles than slots (the extra ones are not simulated)
        self.const_updates = 0
        if obstacle_slots:
            m.geom_conaffinity[self._slot_geoms.ravel()] = 0
            m.geom_rgba[self._slot_geoms.ravel(), 3] = 0.0
            mujoco.mj_setConst(m, self._const_data)

    def reset(self, q0: np.ndarray) -> None:
        mujoco.mj_resetData(self.model, self.data)  # parks the mocap bodies
        self.data.qpos[:] = q0
        self._world_rev = -1
        self._active = 0
        self._park_from(0)
        mujoco.mj_forward(self.model, self.data)

    def read(self) -> PlantState:
        return PlantState(self.data.qpos.copy(), self.data.qvel.copy(), float(self.data.time))

    def apply(self, tau_nm: np.ndarray) -> None:
        self.data.ctrl[:] = tau_nm
        for _ in range(self.substeps):
            mujoco.mj_step(self.model, self.data)

    # -- the world's obstacles -----------------------------------------------------------------------------------

    def set_world(self, world: World) -> None:
        """Put the mocap bodies where the world's obstacles are now (before the next step). On a new revision, also
        give each slot its obstacle's kind and size (geoms enabled, sizes set, ``mj_setConst``) and park the slots
        no longer used."""
        if not self.obstacle_slots:
            if world.count:
                self._overflow(world.count)
            return
        n = min(world.count, self.obstacle_slots)
        rows = world.rows
        if world.rev != self._world_rev:
            if world.count > self.obstacle_slots:
                self._overflow(world.count)
            self._configure(rows[:n])
            self._world_rev = world.rev
        if n:
            self.data.mocap_pos[:n] = rows[:n, COL_POS]
            self.data.mocap_quat[:n] = rows[:n, COL_QUAT]

    def _configure(self, rows: np.ndarray) -> None:
        m, n = self.model, len(rows)
        geoms = self._slot_geoms[:max(n, self._active)]
        m.geom_conaffinity[geoms.ravel()] = 0
        m.geom_rgba[geoms.ravel(), 3] = 0.0
        for i in range(n):
            g = self._slot_geoms[i, int(rows[i, COL_KIND])]
            m.geom_size[g] = rows[i, COL_SIZE]
            m.geom_conaffinity[g] = 1
            m.geom_rgba[g, 3] = OBSTACLE_RGBA[3]
        if n < self._active:
            self._park_from(n)
        self._active = n
        mujoco.mj_setConst(m, self._const_data)
        self.const_updates += 1

    def _park_from(self, first: int) -> None:
        if first < self.obstacle_slots:
            self.data.mocap_pos[first:self.obstacle_slots] = self._park[first:self.obstacle_slots]
            self.data.mocap_quat[first:self.obstacle_slots] = (1.0, 0.0, 0.0, 0.0)

    def _overflow(self, count: int) -> None:
        self.world_overflow += 1
        if self.world_overflow == 1:
            import logging

            logging.getLogger(__name__).warning("the world holds %d obstacles, the plant simulates %d", count,
                                                self.obstacle_slots)

    # -- contacts -------------------------------------------------------------------------------------------------

    def contact_counts(self) -> tuple[int, int]:
        """(self-contacts, arm-obstacle contacts) of the last step. The arm's model excludes the srdf's adjacent
        and never-touching pairs, so a contact between two arm geoms is between two links that should not touch;
        obstacle geoms touch only arm geoms."""
        n = int(self.data.ncon)
        if n == 0:
            return 0, 0
        if not self.obstacle_slots:
            return n, 0
        geoms = self.data.contact.geom[:n]
        obstacle = int(np.count_nonzero(np.any(geoms >= self.first_obstacle_geom, axis=1)))
        return n - obstacle, obstacle

    def obstacles_in_contact(self) -> np.ndarray:
        """The slots (= the world's rows, in order) whose obstacle touched the arm in the last step, ascending
        (called only after contact_counts() reported some; allocates)."""
        n = int(self.data.ncon)
        slots = self._geom_slot[self.data.contact.geom[:n]].max(axis=1)  # an obstacle geom touches only the arm
        return np.unique(slots[slots >= 0])

    def contact_count(self) -> int:
        """Self-contacts of the last step (contact_counts()[0])."""
        return self.contact_counts()[0]

    def summary(self) -> dict:
        return {"obstacle_slots": self.obstacle_slots, "world_const_updates": self.const_updates,
                "world_overflow": self.world_overflow}
