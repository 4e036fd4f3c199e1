"""Kinematics and dynamics figures of the arm benchmark (no flight needed)."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pybullet as pb

from fcu.arm import dynamics as dyn
from fcu.arm.kinematics import approach_angle, inverse_kinematics, planar_reach, tip_position
from sitl import arm_model


def ik_round_trip(n_targets: int = 10_000, seed: int = 7) -> float:
    """Worst FK(IK(p)) − p over random reachable targets, both elbow solutions, m."""
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(n_targets):
        q = (rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi, math.pi), rng.uniform(0.05, math.pi - 0.05)
             * rng.choice((-1.0, 1.0)), rng.uniform(-math.pi, math.pi))
        target = tip_position(q)
        psi = approach_angle(q)
        reach = 1 if planar_reach(q)[0] >= 0.0 else -1  # the arm may reach back over the shoulder
        for elbow in (1, -1):
            sol = inverse_kinematics(target, psi, elbow=elbow, reach=reach, theta1_hint_rad=q[0])
            got = tip_position(sol)
            worst = max(worst, math.dist(got, target))
    return worst


def dynamics_vs_pybullet(n_states: int = 2000, seed: int = 8, payload_kg: float = dyn.PAPER_PACKAGE_KG) -> float:
    """Worst relative difference ‖τ_model − τ_PyBullet‖∞ / ‖τ_PyBullet‖∞ of the planar joints."""
    rng = np.random.default_rng(seed)
    cid = pb.connect(pb.DIRECT)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "arm.urdf"
            path.write_text(arm_model.standalone_arm_urdf(payload_kg))
            body = pb.loadURDF(str(path), useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        for j in range(-1, pb.getNumJoints(body, physicsClientId=cid)):
            pb.changeDynamics(body, j, linearDamping=0, angularDamping=0, jointDamping=0, physicsClientId=cid)
        pb.setGravity(0, 0, -dyn.STANDARD_GRAVITY_M_S2, physicsClientId=cid)
        worst = 0.0
        for _ in range(n_states):
            theta1 = rng.uniform(-math.pi, math.pi)
            q, qd, qdd = (tuple(rng.uniform(-a, a, 3)) for a in (math.pi, 3.0, 10.0))
            tau_pb = pb.calculateInverseDynamics(body, [theta1, *q, 0.0, 0.0], [0.0, *qd, 0.0, 0.0],
                                                 [0.0, *qdd, 0.0, 0.0], physicsClientId=cid)
            expect = np.array(tau_pb[1:4])
            got = np.array(dyn.inverse_dynamics(q, qd, qdd, payload_kg))
            worst = max(worst, float(np.max(np.abs(got - expect)) / max(np.max(np.abs(expect)), 1e-9)))
        return worst
    finally:
        pb.disconnect(cid)
