"""The MuJoCo backend (``--backend mujoco``): the closed-chain model in MuJoCo.

The model (:mod:`.mjcf`, generated from the same :class:`RobotDescription` as the PyBullet
URDF): hinge arms with the rotor inertia as armature, eight uniform rods on ball joints, the
two platform halves (a free body and a slide), and eight ``connect`` equality constraints
closing the loops. Friction and ripple (:func:`delta4_env.friction.joint_loss_torque`), the
external force on the platform centre and the payload come from the plant, as in every
backend.

Solver settings (measured on this mechanism; the tests hold the figures):

- **Euler at 1 ms** (semi-implicit: velocity first), the env's control period: the loops need
  no smaller step. Open loop it is 0.28-0.35 % of the excursion off the converged reference
  (RK4 at 0.25 ms, ``integrator="RK4"``, substeps 4), like PyBullet and the analytic model at
  1 ms; a 0.2 s passive fall loses 10.4 mJ (RK4: < 0.001 mJ);
- **Newton** solver, dense Jacobian (sparse measured slower; 35 dofs, 24 constraint rows
  over-constraining the platform by one): with equality constraints only, the solver's
  problem is quadratic and Newton solves it in one iteration every step (measured: 1.00 on
  average); ``tolerance`` 1e-12 costs nothing then, ``iterations`` 50 is a ceiling never
  reached. CG needed ~16 iterations and stayed 4e-4 rad off, PGS ~50: both slower;
- **constraint softness** ``solref = (2 h, 1)``: the stiffest time constant the ``refsafe``
  rule allows at step h, critically damped; ``solimp`` 0.9999 flat (MuJoCo's largest
  impedance): the constraint's own leak (1 - d) is 1e-4 of the unconstrained acceleration.
  Loop gap at the true points: 4.9e-5 mm on the paper circle, 4.3e-4 mm on the 5x circle
  (the requirement: < 0.05 mm); a softer solimp (0.9, 0.95) gave 0.019 mm, solref 4 h 0.07 mm;
- **friction** linearly implicit: the loss slope d tau_f / d dq becomes the hinge's joint
  damping for the step, which MuJoCo's Euler integrates implicitly (``eulerdamp``), the applied
  torque being tau - tau_f + slope dq: the scheme of the analytic kernel. Explicit friction
  chatters where the Coulomb slope is stiff (0.2 N*m over v_s = 2 mm/s: velocity spread 8.6e-3
  rad/s, creep 3x the law's; implicit: 8e-8 rad/s, the law's creep). The price: MuJoCo solves
  the constraints with M, not M + h D, so with friction the loops open a little more: 0.009 mm
  on the paper circle under paper-rig (explicit: 4.5e-5 mm; PyBullet 0.006 mm), within the
  0.05 mm budget. ``integrator="discrete"`` solves the constraints in the metric M + h D
  (measured 5.9e-5 mm under paper-rig, the same open-loop accuracy) at ~1.6x the step cost;
- no contacts (``contact`` disabled, visual geoms only), no joint damping, no limits, and
  ``autoreset`` off: a diverged state (MuJoCo's own bad qpos/qvel/qacc warnings) raises
  :class:`~delta4_env.errors.PhysicsError` instead of being silently reset; MuJoCo's warnings
  go to :mod:`logging`, not stdout.

One ``mj_step`` of this model takes ~16 us on this machine when it is quiet (~60 000 steps/s),
7-8x faster than PyBullet's ``stepSimulation`` on the same closed-loop motion.

**Stops**: none, as on every delta4 backend. The description's joint limits are enforced where
the rig enforces them: the env ends the episode when a joint leaves them, the safety layer
fades commands near them, the MCU e-stops past them. A stop inside one engine only would be a
difference between the models (PyBullet used to have -35/85 deg and a +-3 rad slide).

Rendering (``rgb_array``) goes through MuJoCo's offscreen renderer; headless it needs EGL or
OSMesa (``MUJOCO_GL``; EGL when unset and no display exists, see :mod:`.render`).
"""

from delta4_env.backends.mujoco.backend import INTEGRATORS, MuJoCoBackend
from delta4_env.backends.mujoco.mjcf import model_xml

__all__ = ["INTEGRATORS", "MuJoCoBackend", "model_xml"]
