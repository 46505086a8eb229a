"""The Panda's dynamics as pybullet has them from the URDF: the joint impedance gains of
libfranka's example controller, a torque-driven arm, and its joint-space inertia matrix.

The twin's arm (:mod:`torchcalli.twin.arm`) runs its program on :class:`SimulatedArm`;
the diagnosis' tracking lag (:mod:`torchcalli.effects.tracking_lag`) linearises it.
"""

from __future__ import annotations

import numpy as np

from torchcalli.errors import TorchcalliError
from torchcalli.robot.urdf import RobotModel

__all__ = ["FRANKA_KD_NMS_RAD", "FRANKA_KP_NM_RAD", "SimulatedArm", "mass_matrix"]

#: Joint stiffness of libfranka's joint impedance example controller, Nm/rad.
FRANKA_KP_NM_RAD = [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0]
#: Joint damping of the same controller, Nm s/rad.
FRANKA_KD_NMS_RAD = [50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0]

#: Constraint-solver iterations per step. Only the finger hold motors and a joint
#: reaching its hard URDF limit are constraints (the arm is torque driven and
#: touches nothing), so a few suffice; pybullet's 50 cost ~15% more per step.
SOLVER_ITERATIONS = 10
#: Gripper finger force, N (the URDF's finger ``<limit effort>``), holding the brush.
FINGER_FORCE_N = 20.0


class SimulatedArm:
    """One pybullet DIRECT client holding the arm, ready to be torque-driven.

    Loads the URDF with a fixed base and its own masses and inertias
    (``URDF_USE_INERTIA_FROM_FILE``; without it pybullet derives them from the
    collision shapes), sets the joints to ``q0`` at rest and closes the fingers
    on the brush. :meth:`close` disconnects; the caller calls it in ``finally``.
    """

    def __init__(self, model: RobotModel) -> None:
        import pybullet as p

        self.p, self.model = p, model
        self.cid = p.connect(p.DIRECT)
        if self.cid < 0:
            raise TorchcalliError("pybullet could not start a physics client for the Panda")

    def setup(
        self, q0: np.ndarray, step_hz: float, gravity: bool, torque_limit_scale: float
    ) -> None:
        """Load the arm at ``q0`` (J,) rad, at rest, stepped at ``step_hz``; motor torques
        limited to ``torque_limit_scale`` times the URDF's ``<limit effort>``."""
        p, cid, model = self.p, self.cid, self.model
        p.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / step_hz,
            numSubSteps=0,
            numSolverIterations=SOLVER_ITERATIONS,
            deterministicOverlappingPairs=1,
            physicsClientId=cid,
        )
        p.setGravity(0.0, 0.0, -9.81 if gravity else 0.0, physicsClientId=cid)
        body = p.loadURDF(
            str(model.urdf),
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=cid,
        )
        self.body = body
        joints = {}
        for j in range(p.getNumJoints(body, physicsClientId=cid)):
            info = p.getJointInfo(body, j, physicsClientId=cid)
            joints[info[1].decode()] = (j, info[2], info[8], info[9], float(info[10]))
        missing = [name for name in model.joint_names if name not in joints]
        if missing:
            raise TorchcalliError(
                f"pybullet's reading of {model.urdf} has no joint {missing[0]}; "
                "set robot.urdf to the URDF the model was built from"
            )
        self.arm = [joints[name][0] for name in model.joint_names]
        effort = np.array([joints[name][4] for name in model.joint_names])
        if not bool((effort > 0).all()):
            name = model.joint_names[int(np.argmin(effort))]
            raise TorchcalliError(
                f"{model.urdf}: {name} has no <limit effort>; the simulated arm needs a torque "
                "limit for every joint"
            )
        self.tau_max = effort * float(torque_limit_scale)
        fingers = [
            (j, low, high)
            for name, (j, kind, low, high, _) in joints.items()
            if kind != p.JOINT_FIXED and name not in model.joint_names
        ]
        for link in range(-1, p.getNumJoints(body, physicsClientId=cid)):
            # Featherstone's per-body velocity damping (pybullet default 0.04) is a
            # numerical aid, not a property of the Panda: only the URDF and the controller act
            p.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
            # nothing to touch and no self-collision: skip the broadphase
            p.setCollisionFilterGroupMask(body, link, 0, 0, physicsClientId=cid)
        for j, value in zip(self.arm, q0.tolist(), strict=True):
            p.resetJointState(body, j, value, 0.0, physicsClientId=cid)
        grip = model.grip_mm / 1000.0
        finger_q = [min(max(grip, low), high) if high > low else grip for _, low, high in fingers]
        for (j, _, _), value in zip(fingers, finger_q, strict=True):
            p.resetJointState(body, j, value, 0.0, physicsClientId=cid)
        if fingers:  # closed on the brush by their own position motors, set once
            p.setJointMotorControlArray(
                body,
                [j for j, _, _ in fingers],
                p.POSITION_CONTROL,
                targetPositions=finger_q,
                forces=[FINGER_FORCE_N] * len(fingers),
                physicsClientId=cid,
            )
        # pybullet motorises every joint with a velocity motor: off, or it fights the torques
        p.setJointMotorControlArray(
            body, self.arm, p.VELOCITY_CONTROL, forces=[0.0] * len(self.arm), physicsClientId=cid
        )
        # the dynamics calls take every movable joint, in joint-index order
        order = sorted(self.arm + [j for j, _, _ in fingers])
        self.slots = [order.index(j) for j in self.arm]
        self.template = [0.0] * len(order)
        for (j, _, _), value in zip(fingers, finger_q, strict=True):
            self.template[order.index(j)] = value

    def full(self, q: list[float], fingers: float | None = None) -> list[float]:
        """Arm values (J,) into the vector of every movable joint: the fingers at their
        held angles, or at ``fingers`` (0 for their velocities)."""
        out = self.template[:] if fingers is None else [fingers] * len(self.template)
        for s, value in zip(self.slots, q, strict=True):
            out[s] = value
        return out

    def run(
        self,
        feed: np.ndarray,
        kp: np.ndarray,
        kd: np.ndarray,
        compensate: bool,
        record: np.ndarray,
        first: int,
    ) -> list[list[float]]:
        """Step once per row of ``feed`` under the PD law; the inner loop of :func:`execute`.

        Args:
            feed: (n, J) Nm, Kp q_d + Kd a dq_d at each step, the state-free part of the law.
            kp, kd: (J,) gains.
            compensate: add C(q, dq) dq + g(q) (pybullet's recursive Newton-Euler with
                zero acceleration, on the same URDF model).
            record: bool per step index, read the state before that step.
            first: step index of row 0.
        Returns:
            The joint angles (J,) at the recorded steps, in order.
        """
        p, cid, body, arm = self.p, self.cid, self.body, self.arm
        get_states, bias_of = p.getJointStates, p.calculateInverseDynamics
        command, step, mode = p.setJointMotorControlArray, p.stepSimulation, p.TORQUE_CONTROL
        kp_l, kd_l, lim_l = kp.tolist(), kd.tolist(), self.tau_max.tolist()
        n, slots = len(arm), self.slots
        # the Panda's arm joints come before its fingers: the full vectors are q + tail
        prefix = slots == list(range(n))
        tail_q, tail_0 = self.template[n:], [0.0] * (len(self.template) - n)
        zeros = [0.0] * len(self.template)
        bias = [0.0] * n
        out = []
        flags = record[first : first + len(feed)].tolist()
        for f_i, wanted in zip(feed.tolist(), flags, strict=False):
            js = get_states(body, arm, physicsClientId=cid)
            q = [s[0] for s in js]
            dq = [s[1] for s in js]
            if wanted:
                out.append(q)
            if compensate:
                if prefix:
                    bias = bias_of(body, q + tail_q, dq + tail_0, zeros, physicsClientId=cid)[:n]
                else:
                    full = bias_of(
                        body, self.full(q), self.full(dq, 0.0), zeros, physicsClientId=cid
                    )
                    bias = [full[s] for s in slots]
            tau = [
                min(max(f + g - kpj * qj - kdj * dqj, -lim), lim)
                for f, g, kpj, qj, kdj, dqj, lim in zip(
                    f_i, bias, kp_l, q, kd_l, dq, lim_l, strict=False
                )
            ]
            command(body, arm, mode, forces=tau, physicsClientId=cid)
            step(physicsClientId=cid)
        return out

    def mass(self, q: np.ndarray) -> np.ndarray:
        """(J, J) kg m^2, the arm's joint-space inertia matrix at ``q`` (J,) rad, the
        fingers at their held angles (pybullet's composite rigid body algorithm)."""
        full = self.full(np.asarray(q, dtype=np.float64).tolist())
        mass = np.asarray(self.p.calculateMassMatrix(self.body, full, physicsClientId=self.cid))
        return mass[np.ix_(self.slots, self.slots)]

    def angles(self) -> list[float]:
        """(J,) rad, the arm's joint angles now."""
        return [s[0] for s in self.p.getJointStates(self.body, self.arm, physicsClientId=self.cid)]

    def close(self) -> None:
        self.p.disconnect(physicsClientId=self.cid)


def mass_matrix(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """(J, J) kg m^2, the joint-space inertia matrix of ``model``'s URDF at joint angles
    ``q`` (J,) rad, as the simulated arm has it (fingers holding the brush)."""
    arm = SimulatedArm(model)
    try:
        arm.setup(
            np.asarray(q, dtype=np.float64), step_hz=1000.0, gravity=True, torque_limit_scale=1.0
        )
        return arm.mass(q)
    finally:
        arm.close()
