"""The delivery arm: kinematics, dynamics, gripper and arm-servo manager (pure modules).

* :mod:`fcu.arm.kinematics` — the paper's DH forward kinematics and closed-form inverse,
  joint limits, arm base frame A (FRD-aligned at the mount) ↔ body FRD.
* :mod:`fcu.arm.dynamics` — M(q), C(q, q̇), G(q) of the planar chain θ2..θ4, inverse and
  forward dynamics, centre of mass, the wrench on the mount.
* :mod:`fcu.arm.gripper` — GRIP_* servo gripper as a transition table with deferred
  command results.
* :mod:`fcu.arm.servo_manager` — ARM_* parameters, trajectories, torque control, the
  IDLE/MOVING/HOLDING/FAULT table, interlocks and the :class:`ArmStatus` message.

Nothing here reads a clock or touches hardware; time is injected in µs.
"""
