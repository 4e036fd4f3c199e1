"""Constants of the simulated DJI Matrice 300-class airframe, with their sources.

Mass, inertia and contact geometry live in the URDF (``sitl/assets/m300.urdf``, built
from these constants by :mod:`sitl.vehicle_urdf`); rotor, motor and drag constants are
here. Figures marked "DJI" are from the M300 RTK specification sheet; the others are
engineering estimates for a vehicle of that size, chosen to be self-consistent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True, slots=True)
class Airframe:
    """Physical constants of the vehicle (SI units, body FLU for PyBullet geometry)."""

    # DJI: 6.3 kg with two TB60 batteries, 9 kg max take-off weight, 895 mm diagonal wheelbase.
    body_mass_kg: float = 6.3
    max_takeoff_mass_kg: float = 9.0
    diagonal_wheelbase_m: float = 0.895
    # Estimated inertia of the airframe alone about its own centre (kg·m²): four
    # ~0.45 kg motor+prop pods at 0.4475 m plus a 3.5 kg central body and batteries.
    body_ixx: float = 0.21
    body_iyy: float = 0.21
    body_izz: float = 0.40
    # Arm (paper: 1.92 kg Delrin arm) and package (8 cm cube, 1000 kg/m³ -> 0.512 kg),
    # carried as one rigid mass below the body until the articulated arm is modelled.
    arm_mass_kg: float = 1.92
    package_mass_kg: float = 0.512
    payload_offset_z_m: float = -0.20  # centre of the rigid arm+package block below the body origin (FLU)
    payload_box_m: tuple[float, float, float] = (0.16, 0.16, 0.12)
    # Landing gear: four feet below the body origin (FLU), sphere radius.
    gear_feet_xy_m: tuple[float, float] = (0.22, 0.30)
    gear_foot_z_m: float = -0.33
    gear_foot_radius_m: float = 0.02
    # Rotors: thrust k_F ω², yaw torque k_M ω². ω_max chosen for 2:1 thrust to weight at
    # the 9 kg take-off mass: 4 · k_F · ω_max² = 2 · 9 kg · g.
    omega_max_rad_s: float = 628.0
    thrust_to_weight: float = 2.0
    yaw_coef_m: float = 0.016  # k_M / k_F, typical of 21-inch propellers
    motor_time_constant_s: float = 0.05  # first-order lag of rotor speed to its PWM command
    pwm_min_us: int = 1000
    pwm_max_us: int = 2000
    # Body drag, quadratic, per body axis (FLU): ½ ρ C_d A, N/(m/s)²; plus a linear rotor
    # drag (blade flapping / induced drag) on the horizontal axes, N/(m/s).
    drag_quad_n_per_m2s2: tuple[float, float, float] = (0.074, 0.074, 0.18)
    drag_lin_n_per_m_s: tuple[float, float, float] = (0.25, 0.25, 0.0)

    @property
    def arm_length_m(self) -> float:
        """Centre to rotor axis, m (half the diagonal wheelbase)."""
        return 0.5 * self.diagonal_wheelbase_m

    @property
    def max_thrust_per_motor_n(self) -> float:
        return self.thrust_to_weight * self.max_takeoff_mass_kg * GRAVITY_M_S2 / 4.0

    @property
    def k_f(self) -> float:
        """Thrust coefficient, N/(rad/s)²."""
        return self.max_thrust_per_motor_n / self.omega_max_rad_s**2

    @property
    def k_m(self) -> float:
        """Yaw-torque coefficient, N·m/(rad/s)²."""
        return self.yaw_coef_m * self.k_f

    def rotor_positions_frd(self) -> tuple[tuple[float, float, float, float], ...]:
        """(x, y, z, yaw sign) of each rotor in body FRD, ArduCopter quad-X order (1 FR, 2 RL, 3 FL, 4 RR)."""
        a = self.arm_length_m / math.sqrt(2.0)
        return ((a, a, 0.0, 1.0), (-a, -a, 0.0, 1.0), (a, -a, 0.0, -1.0), (-a, a, 0.0, -1.0))

    def total_mass(self, payload: bool) -> float:
        return self.body_mass_kg + ((self.arm_mass_kg + self.package_mass_kg) if payload else 0.0)

    def rigid_inertia(self, payload: bool) -> tuple[float, tuple[float, float, float]]:
        """(z of the centre of mass below the body origin, (Ixx, Iyy, Izz) about it), FLU, m and kg·m²."""
        if not payload:
            return 0.0, (self.body_ixx, self.body_iyy, self.body_izz)
        mb, mp = self.body_mass_kg, self.arm_mass_kg + self.package_mass_kg
        zp = self.payload_offset_z_m
        zc = mp * zp / (mb + mp)
        bx, by, bz = self.payload_box_m
        own = (mp * (by**2 + bz**2) / 12.0, mp * (bx**2 + bz**2) / 12.0, mp * (bx**2 + by**2) / 12.0)
        shift_b = mb * zc**2
        shift_p = mp * (zp - zc) ** 2
        return zc, (self.body_ixx + own[0] + shift_b + shift_p,
                    self.body_iyy + own[1] + shift_b + shift_p,
                    self.body_izz + own[2])


M300 = Airframe()
