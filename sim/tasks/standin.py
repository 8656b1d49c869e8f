"""A gripper stand-in for testing tasks without the arm: the held object hangs on a force-limited constraint.

`physics()` opens a DIRECT client with the workcell's physics settings (240 Hz, 4 substeps, 100 iterations)
and a table top at z = 0. `FloatingGrip` holds a body by its grasp pose relative to a virtual TCP; moving the
TCP drags the object with at most `force` newtons, like a compliant, force-capped arm.
"""
from __future__ import annotations

import numpy as np
import pybullet as p

from schema import PHYSICS_HZ

SUBSTEPS = 4
SOLVER_ITERATIONS = 100


def physics(substeps: int = SUBSTEPS, iterations: int = SOLVER_ITERATIONS) -> tuple[int, int]:
    """(client, table body); fewer substeps/iterations give the harsh settings that let pins through walls."""
    client = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    p.setPhysicsEngineParameter(fixedTimeStep=1.0 / PHYSICS_HZ, numSubSteps=substeps,
                                numSolverIterations=iterations, physicsClientId=client)
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.5, 0.5, 0.02], physicsClientId=client)
    table = p.createMultiBody(0, shape, -1, [0.45, 0.0, -0.02], physicsClientId=client)
    p.changeDynamics(table, -1, lateralFriction=0.5, physicsClientId=client)
    return client, table


class FloatingGrip:
    def __init__(self, client: int, body: int, grasp, tcp_pos, tcp_quat, force: float):
        self.client, self.body = client, body
        pos_in_tcp, quat_in_tcp = grasp
        # the constraint holds the TCP frame, expressed in the object's frame, at the commanded TCP pose
        self.tcp_in_obj = p.invertTransform(pos_in_tcp, quat_in_tcp)
        self.cid = p.createConstraint(body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], self.tcp_in_obj[0], tcp_pos,
                                      self.tcp_in_obj[1], tcp_quat, physicsClientId=client)
        self.quat = tuple(tcp_quat)
        self.move(tcp_pos, tcp_quat, force)

    def move(self, tcp_pos, tcp_quat=None, force=None) -> None:
        self.quat = tuple(tcp_quat) if tcp_quat is not None else self.quat
        kw = {} if force is None else {"maxForce": float(force)}
        p.changeConstraint(self.cid, jointChildPivot=list(tcp_pos), jointChildFrameOrientation=self.quat,
                           physicsClientId=self.client, **kw)

    def tcp_pose(self):
        """Where the TCP actually is (the object may lag the command under a force cap)."""
        pos, quat = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        return p.multiplyTransforms(pos, quat, *self.tcp_in_obj)

    def release(self) -> None:
        p.removeConstraint(self.cid, physicsClientId=self.client)


def step(client: int, scene, n: int = 1) -> None:
    for _ in range(n):
        p.stepSimulation(physicsClientId=client)
        scene.track()


def push(client: int, scene, grip: FloatingGrip, start, direction, distance: float, speed: float,
         force: float, lead: float | None = 1.5e-3) -> None:
    """Move the TCP from `start` along `direction` by `distance` at `speed` with a force cap.

    lead: the command stays at most this far ahead of the actual TCP (a careful, compliant push, as the
    REFERENCE advises); None lets it run freely ahead (a forced push that leans on the full cap).
    """
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    start = np.asarray(start, float)
    dt, s = 1.0 / PHYSICS_HZ, 0.0
    for _ in range(int(np.ceil(distance / (speed * dt))) + PHYSICS_HZ // 2):  # + 0.5 s to settle
        s = min(s + speed * dt, distance)
        if lead is not None:
            actual = float(np.dot(np.asarray(grip.tcp_pose()[0]) - start, direction))
            s = min(s, actual + lead)
        grip.move(start + s * direction, force=force)
        step(client, scene)
