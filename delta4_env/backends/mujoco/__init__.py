"""The MuJoCo backend (``--backend mujoco``): the closed-chain model in MuJoCo.

The model (:mod:`.mjcf`, generated from the same :class:`RobotDescription` as the PyBullet
URDF): hinge arms with the rotor inertia as armature, eight uniform rods on ball joints, the
two platform halves (a free body and a slide), and eight ``connect`` equality constraints
closing the loops. Friction and ripple (:func:`delta4_env.friction.joint_loss_torque`), the
external force on the platform centre and the payload come from the plant, as in every
backend.

Solver settings (measured on this mechanism; the figures are in ``tests/test_mujoco.py``):

- **Euler at 1 ms** (semi-implicit: velocity first), the env's control period: the loops need
  no smaller step. RK4 at 0.25 ms is the converged reference of the cross-validation;
- **Newton** solver: the eight connect constraints (24 rows, over-constraining the platform
  by one) converge in 1-2 iterations from the warm start; dense Jacobian (35 dofs);
  ``tolerance`` 1e-12 so the solver never stops on a loose criterion, ``iterations`` 50 as a
  ceiling it does not reach;
- **constraint softness** ``solref = (2 h, 1)``: the stiffest time constant the ``refsafe``
  rule allows at step h, critically damped; ``solimp`` 0.9999 flat: the constraint's own leak
  (1 - d) is 1e-4 of the unconstrained acceleration. Measured loop gap: far below 0.05 mm on
  the paper circle and on the 5x circle;
- no contacts (``contact`` disabled, visual geoms only), no joint damping, no limits, and
  ``autoreset`` off: a diverged state raises :class:`~delta4_env.errors.PhysicsError`
  instead of being silently reset.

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
