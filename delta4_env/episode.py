"""One episode's recipe, written once: what the env prepares per plant and per reset, shared
with every batch of robots (the vector env, the studies' batched episodes).

Per plant (once per env, once per robot of a batch): :func:`step_parameters` packs what the
two step kernels of :mod:`delta4_env._kernels` read (the command path: the authority, an
actuator fault, the safety layer's limits; the sensor path: encoder resolution, velocity by
difference, the closure and joint limits of termination).

Per reset, in this order (the env's and every batch's draws from the episode's generator):

1. the task draws its reference (:meth:`delta4_env.tasks.base.Task.reset`; a single trajectory
   draws nothing, so the plant's draws are then the generator's first, as an emulated plant
   makes them from the episode seed: :data:`delta4_env.plant_spec.SEED_RULE`);
2. :func:`episode_plant`: the motors' torque-ripple phases, drawn when the preset leaves them
   unknown (4 uniform draws in [0, 2 pi));
3. :func:`start_state`: the reference's first sample, with the platform pose from forward
   kinematics (eq 4) of the true (model-error) description;
4. then, every control step, the sensor noise (4 angle values if the angle std > 0, then 4
   velocity values if the velocity std > 0).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from delta4_env import kinematics
from delta4_env.backends.base import PlantConfig
from delta4_env.description import RobotDescription
from delta4_env.disturbances import Disturbances, SensorModel
from delta4_env.safety import SafetyLimits
from delta4_env.trajectories import JointReference


@dataclasses.dataclass(frozen=True)
class StepParameters:
    """The step kernels' packed parameters of one plant."""

    command: np.ndarray  # [action torque, fault scale, safety torque, lower, upper, vmax]
    sense: np.ndarray  # [resolution, diff_dt, max closure, joint lower, joint upper]
    sense_at_reset: np.ndarray  # the same, velocity not differenced (no previous sample)
    fault_joint: int  # -1: no actuator fault
    fault_start: float  # s


def step_parameters(
    description: RobotDescription,
    disturbances: Disturbances,
    sensors: SensorModel,
    safety: SafetyLimits,
    action_torque: float,
    control_dt: float,
    max_closure_error: float,
) -> StepParameters:
    """The command and sensor paths' parameters for one plant (see the module docstring)."""
    fault = disturbances.fault
    command = np.array(
        [
            action_torque,
            fault.scale if fault is not None else 1.0,
            safety.torque,
            safety.lower,
            safety.upper,
            safety.velocity,
        ]
    )
    diff_dt = control_dt if sensors.velocity_from_difference else 0.0
    d = description
    sense = np.array([sensors.resolution, diff_dt, max_closure_error, d.joint_lower, d.joint_upper])
    at_reset = sense.copy()
    at_reset[1] = 0.0
    return StepParameters(
        command,
        sense,
        at_reset,
        fault.joint if fault is not None else -1,
        fault.start if fault is not None else math.inf,
    )


def episode_plant(
    plant: PlantConfig, disturbances: Disturbances, rng: np.random.Generator
) -> PlantConfig:
    """The episode's plant: the ripple phases drawn from ``rng`` when the preset leaves them
    unknown (step 2 of the recipe)."""
    if disturbances.ripple_phase is None and any(plant.ripple_amplitude):
        phases = tuple(rng.uniform(0.0, 2.0 * math.pi, 4).tolist())
        return dataclasses.replace(plant, ripple_phase=phases)
    return plant


def start_state(
    plant: PlantConfig, description: RobotDescription, reference: JointReference
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q0, dq0, pose0): the reference's first sample; under a model error the true platform
    pose of those joint angles (step 3 of the recipe)."""
    q0, dq0, pose0 = reference.q[0], reference.dq[0], reference.x[0]
    if plant.description is not description:  # model error: the truth differs
        pose0, _ = kinematics.forward(plant.description, q0, pose0)
    return q0, dq0, np.asarray(pose0)


__all__ = ["StepParameters", "episode_plant", "start_state", "step_parameters"]
