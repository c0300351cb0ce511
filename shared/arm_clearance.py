"""Is an obstacle clear of the arm? The signed distance of an obstacle to the arm's link spheres at a configuration q,
and the robot side's refusal of an obstacle placed inside the arm (issue 24).

The geometry is the obstacle collision cost's (docs/collision.md): the link spheres of ``cost.collision.spheres``,
or the shipped file that covers each link's mesh and the plant's primitive shapes
(shared.link_spheres.plant_spheres_path), placed by Pinocchio's forward kinematics, and the signed distance of
each arm sphere (centre c, radius r) to the obstacle's exact shape (shared.world; negative where they overlap):

=========== ========================================================================================================
sphere      \\|c - p\\| - R - r
box         the box's signed distance function at x = Q^T (c - p) (Q from its (w, x, y, z) quaternion, half extents
            h): with q = \\|x\\| - h per axis, \\|max(q, 0)\\| + min(max(q_x, q_y, q_z), 0), minus r
capsule     \\|c - p - s z\\| - R - r, z = Q's third column, s = clamp((c - p) . z, -h, h)
=========== ========================================================================================================

(solver_side/reference.py has the same three, the NumPy twin of the cost's kernels; tests/test_arm_clearance.py
checks that they agree.) An obstacle is **inside the arm** when some sphere is closer to it than the margin
(``safety.obstacle_margin_m``, 1 cm by default): MuJoCo would start with the shapes interpenetrating and push the
arm out of the obstacle with unbounded force (the obstacles are mocap bodies), so such an obstacle is refused with
the reason ``inside_arm``: added or moved over the live endpoint (robot_side/goal_server.py, at the arm's
configuration of the tick that reads the request), or in the scene file at start (robot_side/cli.py, against
``robot.start_q``). Only the placing is checked: a moving obstacle that reaches the arm later is the contact
brake's (robot_side/loop.py) and the plant's (the obstacle stops where it touched: shared.world.World.stop).

The arm's fixed base has no spheres (docs/collision.md, "Which spheres"), so an obstacle inside the base alone is
not refused; its contact is counted and braked on like any other.
"""

from __future__ import annotations

import numpy as np

from shared.errors import ModelError
from shared.geometry import rotation_from_quat_wxyz
from shared.link_spheres import checked_q
from shared.world import BOX, CAPSULE, KINDS, Obstacle, WorldReject

DEFAULT_MARGIN_M = 0.01  # safety.obstacle_margin_m's default


def signed_distances(centres: np.ndarray, radii: np.ndarray, ob: Obstacle) -> np.ndarray:
    """The signed distance [m] of each arm sphere (centres (N, 3), radii (N,), base frame) to obstacle ``ob``."""
    d = centres - np.asarray(ob.position)
    if ob.kind == BOX:
        local = d @ rotation_from_quat_wxyz(ob.quaternion)  # rows: Q^T (c - p)
        q = np.abs(local) - np.asarray(ob.size)
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0) - radii
    if ob.kind == CAPSULE:
        axis = rotation_from_quat_wxyz(ob.quaternion)[:, 2]
        s = np.clip(d @ axis, -ob.size[1], ob.size[1])
        return np.linalg.norm(d - s[:, None] * axis, axis=1) - ob.size[0] - radii
    return np.linalg.norm(d, axis=1) - ob.size[0] - radii


class ArmClearance:
    """The link spheres of one arm, placed at any configuration, and the inside-the-arm test of an obstacle.

    Built once (it loads the spheres and the arm's Pinocchio model); :meth:`check` costs one forward-kinematics pass
    and one distance per sphere (40 for the FR3), and runs only when an obstacle is placed, never on a plain tick.
    """

    def __init__(self, arm: str, spheres_path: str = "", margin_m: float = DEFAULT_MARGIN_M) -> None:
        import pinocchio as pin

        from shared.link_spheres import ARMS, joint_frame_spheres, load_link_spheres, plant_spheres_path

        if arm not in ARMS:
            raise ModelError(f"unknown arm {arm!r}: expected one of {sorted(ARMS)} (arms with link spheres)")
        self._pin = pin
        self.arm = arm
        self.margin_m = float(margin_m)
        self.model = ARMS[arm].model()
        self._data = self.model.createData()
        spheres = load_link_spheres(arm, path=spheres_path or plant_spheres_path(arm), model=self.model)
        js = joint_frame_spheres(spheres, self.model)
        self._joint, self._centre, self.radius = js.joint, js.centre, js.radius
        self.link = js.link
        # each sphere's index within its link, for the reply: "panda_link4 sphere 2"
        self.index_in_link = np.array([js.link[:i].count(name) for i, name in enumerate(js.link)])
        self._frames = np.zeros((self.model.njoints, 4, 4))  # oMi of each joint at _q, homogeneous
        self._q = np.full(self.model.nq, np.nan)  # the configuration _centres is placed at
        self._centres = np.zeros_like(self._centre)

    @classmethod
    def from_config(cls, cfg) -> ArmClearance | None:
        """The clearance test of ``cfg.model.robot`` with the collision cost's spheres (``cost.collision.spheres``)
        and ``safety.obstacle_margin_m``; None for an arm without link spheres (planar2: nothing to hit)."""
        from shared.link_spheres import ARMS

        if cfg.model.robot not in ARMS:
            return None
        return cls(cfg.model.robot, cfg.cost.collision.spheres, cfg.safety.obstacle_margin_m)

    def spheres_at(self, q) -> tuple[np.ndarray, np.ndarray]:
        """The spheres' centres (N, 3) [m] in the base frame at joint angles ``q`` [rad], and their radii (N,).
        The centres are an internal buffer, placed again only when ``q`` changed (several obstacles placed in one
        tick cost one forward-kinematics pass)."""
        q = checked_q(q, self.model.nq)
        if not np.array_equal(q, self._q):
            self._pin.forwardKinematics(self.model, self._data, q)
            frames, oMi = self._frames, self._data.oMi
            for j in range(1, self.model.njoints):
                frames[j] = oMi[j].homogeneous
            f = frames[self._joint]
            np.add(np.einsum("sab,sb->sa", f[:, :3, :3], self._centre), f[:, :3, 3], out=self._centres)
            self._q[:] = q
        return self._centres, self.radius

    def nearest(self, ob: Obstacle, q) -> tuple[float, int]:
        """(the smallest signed distance [m] of the arm's spheres at ``q`` to ``ob``, the index of that sphere)."""
        centres, radii = self.spheres_at(q)
        d = signed_distances(centres, radii, ob)
        i = int(np.argmin(d))
        return float(d[i]), i

    def check(self, ob: Obstacle, q, field: str = "position", at: str = "the arm's current configuration") -> None:
        """Refuse ``ob`` (WorldReject ``inside_arm``, naming the sphere and the distance) when it is closer than the
        margin to the arm's spheres at ``q``; ``at`` names that configuration in the detail."""
        d, i = self.nearest(ob, q)
        if d >= self.margin_m:
            return
        sphere = f"{self.link[i]} sphere {int(self.index_in_link[i])}"
        got = f"overlapping {sphere} by {-d * 1e3:.1f} mm" if d < 0.0 else f"only {d * 1e3:.1f} mm from {sphere}"
        raise WorldReject("inside_arm", field, f"an obstacle at least {self.margin_m * 1e3:g} mm clear of the arm's "
                          f"link spheres (safety.obstacle_margin_m) at {at}, got {KINDS[ob.kind]} {ob.id} {got}")
