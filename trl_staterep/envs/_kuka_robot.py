"""The Kuka iiwa arm with its two-finger gripper, as in pybullet's ``pybullet_envs/bullet/kuka.py``.

Same model (``kuka_iiwa/kuka_with_gripper2.sdf``), base pose, start joint positions, motor
forces, fixed downward orientation and workspace clipping as the original ``Kuka`` class,
with two changes that do not alter its behaviour: every call names its own pybullet client
(so several arms can live in one process), and the tray is loaded by the environment rather
than by the arm.

One change does alter it, slightly: the inverse kinematics. The original sets
``useNullSpace = 21``, so its ``== 1`` null-space branch is never taken and it calls
``calculateInverseKinematics(uid, 6, pos, orn, jointDamping=[1e-5] * 14)``. Ours
(``ik="null_space"``, the default) passes the null-space limits, ranges and rest poses that
the original spells out but does not use. The end effector then differs from the original's
by up to ~6 mm over a scripted descent (an audit, session 18), and scripted success is the
same (0.858 against 0.860, ``results/kuka_env_benchmark.md``, measured with this IK).
``ik="original"`` makes the original's call: the arm then matches the original ``Kuka`` to
the pybullet step. The default stays for the recorded results and datasets, which were made
with it.

Example:
    >>> import pybullet as p, pybullet_data
    >>> cid = p.connect(p.DIRECT)
    >>> arm = KukaArm(cid, pybullet_data.getDataPath())
    >>> arm.apply_action([0.0, 0.0, -0.06, 0.0, 0.3])
    >>> round(arm.ee_target[2], 2)
    0.44
    >>> p.disconnect(cid)
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import pybullet as p

# Start joint positions of the original (kuka.py); 14 joints: 7 arm, 7 gripper.
JOINT_POSITIONS = (
    0.006418,
    0.413184,
    -0.011401,
    -1.589317,
    0.005379,
    1.137684,
    -0.006539,
    0.000048,
    -0.299912,
    0.000000,
    -0.000043,
    0.299960,
    0.000000,
    -0.000200,
)
EE_START = (0.537, 0.0, 0.5)
# The original's jd (kuka.py): the damping of the IK call it makes.
JOINT_DAMPING = [0.00001] * 14
IK_MODES = ("null_space", "original")
X_LIMITS = (0.50, 0.65)
Y_LIMITS = (-0.17, 0.22)


class KukaArm:
    """Kuka iiwa + gripper driven by end-effector displacements through inverse kinematics.

    Args:
        client: pybullet physics client id that owns the arm.
        urdf_root: folder holding ``kuka_iiwa/kuka_with_gripper2.sdf`` (pybullet_data).
        ik: ``"null_space"`` (default) or ``"original"``, the call the original makes (see
            the module docstring).

    Example:
        >>> import pybullet as p, pybullet_data
        >>> cid = p.connect(p.DIRECT)
        >>> arm = KukaArm(cid, pybullet_data.getDataPath())
        >>> len(arm.ee_position())
        3
        >>> p.disconnect(cid)
    """

    max_velocity = 0.35
    max_force = 200.0
    finger_a_force = 2.0
    finger_b_force = 2.5
    finger_tip_force = 2.0
    ee_index = 6
    gripper_index = 7
    lower_limits = [-0.967, -2, -2.96, 0.19, -2.96, -2.09, -3.05]
    upper_limits = [0.967, 2, 2.96, 2.29, 2.96, 2.09, 3.05]
    joint_ranges = [5.8, 4, 5.8, 4, 5.8, 4, 6]
    rest_poses = [0, 0, 0, 0.5 * math.pi, 0, -math.pi * 0.5 * 0.66, 0]

    def __init__(self, client: int, urdf_root: str, ik: str = "null_space") -> None:
        if ik not in IK_MODES:
            raise ValueError(f"KukaArm: ik must be one of {list(IK_MODES)}, got {ik!r}")
        self.ik = ik
        self.client = client
        self.uid = p.loadSDF(
            os.path.join(urdf_root, "kuka_iiwa/kuka_with_gripper2.sdf"), physicsClientId=client
        )[0]
        p.resetBasePositionAndOrientation(
            self.uid, [-0.1, 0.0, 0.07], [0.0, 0.0, 0.0, 1.0], physicsClientId=client
        )
        self.num_joints = p.getNumJoints(self.uid, physicsClientId=client)
        self._down = p.getQuaternionFromEuler([0, -math.pi, 0])
        self.reset()

    def reset(self) -> None:
        """Put the joints at the start pose and hold them there (the original ``Kuka.reset``)."""
        for j in range(self.num_joints):
            p.resetJointState(self.uid, j, JOINT_POSITIONS[j], physicsClientId=self.client)
        self.hold_start_pose()
        self.reset_targets()

    def hold_start_pose(self) -> None:
        """Command every joint to its start position with the arm's maximum force."""
        for j in range(self.num_joints):
            p.setJointMotorControl2(
                self.uid,
                j,
                p.POSITION_CONTROL,
                targetPosition=JOINT_POSITIONS[j],
                force=self.max_force,
                physicsClientId=self.client,
            )

    def reset_targets(self) -> None:
        """Reset the commanded end-effector position and gripper yaw to the start values."""
        self.ee_target = list(EE_START)
        self.ee_angle = 0.0

    def apply_action(self, command: Sequence[float]) -> None:
        """Apply ``[dx, dy, dz, da, finger_angle]`` exactly as the original ``applyAction``.

        x and y of the target are clipped to the workspace, z is not (as in the original).
        """
        dx, dy, dz, da, finger_angle = command
        c, uid = self.client, self.uid
        t = self.ee_target
        t[0] = min(max(t[0] + dx, X_LIMITS[0]), X_LIMITS[1])
        t[1] = min(max(t[1] + dy, Y_LIMITS[0]), Y_LIMITS[1])
        t[2] = t[2] + dz
        self.ee_angle += da
        if self.ik == "original":
            poses = p.calculateInverseKinematics(
                uid, self.ee_index, t, self._down, jointDamping=JOINT_DAMPING, physicsClientId=c
            )
        else:
            poses = p.calculateInverseKinematics(
                uid,
                self.ee_index,
                t,
                self._down,
                self.lower_limits,
                self.upper_limits,
                self.joint_ranges,
                self.rest_poses,
                physicsClientId=c,
            )
        for i in range(self.ee_index + 1):
            p.setJointMotorControl2(
                bodyUniqueId=uid,
                jointIndex=i,
                controlMode=p.POSITION_CONTROL,
                targetPosition=poses[i],
                targetVelocity=0,
                force=self.max_force,
                maxVelocity=self.max_velocity,
                positionGain=0.3,
                velocityGain=1,
                physicsClientId=c,
            )
        p.setJointMotorControl2(
            uid,
            7,
            p.POSITION_CONTROL,
            targetPosition=self.ee_angle,
            force=self.max_force,
            physicsClientId=c,
        )
        p.setJointMotorControl2(
            uid,
            8,
            p.POSITION_CONTROL,
            targetPosition=-finger_angle,
            force=self.finger_a_force,
            physicsClientId=c,
        )
        p.setJointMotorControl2(
            uid,
            11,
            p.POSITION_CONTROL,
            targetPosition=finger_angle,
            force=self.finger_b_force,
            physicsClientId=c,
        )
        p.setJointMotorControl2(
            uid,
            10,
            p.POSITION_CONTROL,
            targetPosition=0,
            force=self.finger_tip_force,
            physicsClientId=c,
        )
        p.setJointMotorControl2(
            uid,
            13,
            p.POSITION_CONTROL,
            targetPosition=0,
            force=self.finger_tip_force,
            physicsClientId=c,
        )

    def ee_pose(self) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """World position and xyzw orientation of the end-effector link (link 6)."""
        s = p.getLinkState(self.uid, self.ee_index, physicsClientId=self.client)
        return s[0], s[1]

    def ee_position(self) -> tuple[float, float, float]:
        """World position of the end-effector link, the one the auto-grasp test reads."""
        return self.ee_pose()[0]
