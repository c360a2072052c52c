"""Analytic joint-space dynamics of the Par4 robot, eq (5): M(q) q_ddot + C(q, q_dot) q_dot + G(q)
+ tau_f = tau, and a fast backend that integrates it.

Model (derived by virtual work; every body uniform, as in the engines' models):

- each rod's mass is first lumped half to its elbow end (a point mass at L1 on the upper arm)
  and half to its platform end (added to its platform half), then corrected to the exact
  uniform rod: with end velocities v_A, v_B a rod's kinetic energy is (m/6)(|v_A|^2 + v_A.v_B
  + |v_B|^2) + (m r^2/8) |v_B - v_A|^2 / L2^2 (the last term its transverse spin, radius r), the
  lumped (m/4)(|v_A|^2 + |v_B|^2) less 1/2 mu_rod |a_dot|^2 with a = D - A the rod and
  mu_rod = m/6 - m r^2 / (4 L2^2). The lumping alone gives a rod m L2^2/4 of transverse inertia,
  three times a slender rod's m L2^2/12 (7-8 % of the open-loop response); the rod's spin about
  its own axis is not excited (ball joints at both ends);
- upper arm: uniform bar of radius r_u, inertia ``upper_arm_mass * (L1^2 / 3 + r_u^2 / 4)``
  about the joint axis, plus ``rotor_inertia``, plus the elbow point masses (``rod_mass`` per
  arm: two rods, half each);
- the platform is two translating halves, half A (half_sign +1) moving with p_dot + l theta_dot y
  and half B with p_dot - l theta_dot y, l = theta_lever / 2; each half weighs
  ``platform_half_mass + payload_mass / 2`` plus ``rod_mass`` per arm it carries. Their kinetic
  energy gives a constant 4x4 mass matrix M_x in x = (X, Y, Z, theta) (the halves' inertia
  ``platform_half_inertia`` does not enter: they do not rotate);
- gravity is -9.81 m/s^2 along z; no joint limits, slide limit or contacts are modelled (no
  backend has stops: the env ends an episode at the description's joint limits).

With J_x = dx/dq (the inverse of :func:`delta4_env.kinematics.jacobian`) and the exact
x_ddot = J_x q_ddot + J_x_dot q_dot (the bias J_x_dot q_dot from the twice-differentiated closure
equations, as in :func:`delta4_env.kinematics.joint_accelerations` with x_ddot = 0):

    M(q)  = I_arm * 1 + J_x^T M_x J_x - mu sum_i J_rel_i^T J_rel_i
    C q_dot = J_x^T M_x J_x_dot q_dot - mu sum_i J_rel_i^T (J_rel_i_dot q_dot)
    G(q)  = -(m_u / 2 + m_rod) g L1 cos(q_i) + J_x^T (0, 0, m_platform g, 0)

with a_i_dot = J_rel_i q_dot the rate of arm i's rod vector (J_rel_i = J_D_i J_x - A_i' e_i^T)
and mu = 2 mu_rod per arm; gravity is unchanged (a rod's centre of mass is its midpoint).

An external force F on the platform centre adds J_x^T (F, 0) to the joint torques.

Two implementations of the same equations: pure-numpy functions built on
:mod:`delta4_env.kinematics` (:mod:`.model`, the reference, vectorized over a leading batch
axis), and a numba kernel (:mod:`.kernel`) that steps N robots in one compiled loop, each robot
with its own plant if asked (:meth:`AnalyticBatch.from_plants`). :class:`AnalyticBatch`
integrates with semi-implicit Euler (default) or ROS2, a 2nd-order Rosenbrock method, at
h = control_dt / substeps; in both the friction slope is taken implicitly (near dq = 0 it is
coulomb / stribeck_velocity, too stiff for an explicit 1 ms step).
The pose x is tracked by Newton on eq (1) from a second-order Taylor predictor.

Measured on one core of this machine (``python -m delta4_env.backends.analytic``): one
:class:`AnalyticBackend` step 4.5 us (Euler) / 5.3 us (ROS2), i.e. >200x real time at 1 kHz;
:class:`AnalyticBatch` with N = 256, 1.2e6 (Euler) / 6.1e5 (ROS2) robot-steps/s. Accuracy at
1 ms against a fine-step reference over 0.5 s (5x-speed circle under a stiff PD): Euler 0.012
deg, ROS2 3e-6 deg.
"""

from delta4_env.backends.analytic.backend import (
    AnalyticBackend,
    batched_steps_per_second,
    benchmark,
)
from delta4_env.backends.analytic.batch import AnalyticBatch, plant_friction
from delta4_env.backends.analytic.kernel import (
    EULER,
    FK_FAILED,
    INTEGRATORS,
    NON_FINITE,
    OK,
    ROS2,
    SINGULAR,
    kernel_parameters,
)
from delta4_env.backends.analytic.model import (
    FK_MAX_ITER,
    FK_TOL,
    GRAVITY,
    LumpedModel,
    _pose_bias,
    bias_forces,
    energy,
    forward_dynamics,
    gravity_torque,
    inverse_dynamics,
    lumped_model,
    mass_matrix,
    task_jacobian,
)

__all__ = [
    "EULER",
    "FK_FAILED",
    "FK_MAX_ITER",
    "FK_TOL",
    "GRAVITY",
    "INTEGRATORS",
    "NON_FINITE",
    "OK",
    "ROS2",
    "SINGULAR",
    "AnalyticBackend",
    "AnalyticBatch",
    "LumpedModel",
    "_pose_bias",
    "batched_steps_per_second",
    "benchmark",
    "bias_forces",
    "energy",
    "forward_dynamics",
    "gravity_torque",
    "inverse_dynamics",
    "kernel_parameters",
    "lumped_model",
    "mass_matrix",
    "plant_friction",
    "task_jacobian",
]
