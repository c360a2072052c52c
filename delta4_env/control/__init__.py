"""Control pieces the core's command path shares with the hardware adapter and the agents:
the residual mixing under the rig's authority (:mod:`.mixing`) and the joint servo of the rig's
approach (:mod:`.joint_pd`). The paper's laws are in :mod:`baselines`."""
