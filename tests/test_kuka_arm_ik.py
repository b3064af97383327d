"""KukaArm against the original pybullet ``Kuka`` class, loaded from the installed wheel.

The original sets ``useNullSpace = 21``, so it never takes its null-space IK branch; our
default does (the recorded results' form). ``ik="original"`` must make the original's call:
the end effector then follows the original's to the step.
"""

from __future__ import annotations

import importlib.util
import os

import numpy as np
import pybullet as p
import pybullet_data
import pytest

from trl_staterep.envs._kuka_robot import KukaArm
from trl_staterep.envs.kuka import KukaGraspEnv

ORIGINAL = os.path.join(os.path.dirname(p.__file__), "pybullet_envs", "bullet", "kuka.py")


def _original_kuka():
    spec = importlib.util.spec_from_file_location("original_kuka", ORIGINAL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # imports only pybullet, numpy, math, os
    return module


def _world(client: int, root: str) -> None:
    p.setPhysicsEngineParameter(numSolverIterations=150, physicsClientId=client)
    p.setTimeStep(1 / 240, physicsClientId=client)
    p.loadURDF(os.path.join(root, "plane.urdf"), [0, 0, -1], physicsClientId=client)
    p.loadURDF(
        os.path.join(root, "table/table.urdf"),
        [0.5, 0, -0.82],
        [0, 0, 0, 1],
        physicsClientId=client,
    )
    p.setGravity(0, 0, -10, physicsClientId=client)


def _worst_gap_mm(ik: str, steps: int = 6) -> float:
    """The largest end-effector gap to the original over a random scripted descent."""
    if not os.path.exists(ORIGINAL):
        pytest.skip("the pybullet wheel ships no pybullet_envs/bullet/kuka.py")
    root = pybullet_data.getDataPath()
    c0 = p.connect(p.DIRECT)  # the original class uses the default client: the first one
    c1 = p.connect(p.DIRECT)
    try:
        _world(c0, root)
        original = _original_kuka().Kuka(urdfRootPath=root, timeStep=1 / 240)
        p.stepSimulation(physicsClientId=c0)
        _world(c1, root)
        ours = KukaArm(c1, root, ik=ik)
        p.loadURDF(
            os.path.join(root, "tray/tray.urdf"),
            [0.64, 0.075, -0.19],
            [0, 0, 1, 0],
            physicsClientId=c1,
        )
        p.stepSimulation(physicsClientId=c1)
        rng = np.random.default_rng(1)
        worst = 0.0
        for _ in range(steps):
            a = rng.uniform(-1, 1, 4)
            command = [0.06 * a[0], 0.06 * a[1], -0.06, 0.25 * a[3], 0.3]
            original.applyAction(list(command))
            ours.apply_action(list(command))
            for _ in range(80):
                p.stepSimulation(physicsClientId=c0)
                p.stepSimulation(physicsClientId=c1)
            e0 = np.array(p.getLinkState(original.kukaUid, 6, physicsClientId=c0)[0])
            worst = max(worst, float(np.linalg.norm(e0 - np.array(ours.ee_position()))) * 1000)
        return worst
    finally:
        p.disconnect(c1)
        p.disconnect(c0)


def test_ik_original_follows_the_original_arm_and_the_default_differs_by_millimetres():
    assert _worst_gap_mm("original") < 1e-3
    assert 1.0 < _worst_gap_mm("null_space") < 20.0  # the documented deviation (~6 mm)


def test_the_env_passes_ik_to_its_arm_and_refuses_an_unknown_one():
    env = KukaGraspEnv(image_size=16, num_objects=1, ik="original")
    try:
        env.reset(seed=0)
        assert env._arm.ik == "original"
    finally:
        env.close()
    with pytest.raises(ValueError, match="KukaGraspEnv: ik"):
        KukaGraspEnv(image_size=16, num_objects=1, ik="jacobian")
