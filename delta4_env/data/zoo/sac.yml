# RL Zoo (rl_zoo3) hyperparameters: SAC from scratch (no residual) on delta4's 100 Hz ids.
# docs/environment.md, "Training": the file is read by the Zoo as it is,
#
#   python -m rl_zoo3.train --algo sac --env Delta4Track-Analytic-100Hz-v1 \
#       --gym-packages delta4_env --conf-file "$(python -m delta4_env.zoo sac)"
#
# and by tests/test_zoo.py, which builds stable-baselines3's SAC with these keyword arguments.
# The env needs no wrapper and no normalization: the reward is bounded in [0, 1] per step
# (a termination earns nothing from then on), the observation is O(1) (e, eps in degrees) and
# the action is [-1, 1]^4 (the rig's authority). An agent step is 10 ms (frame_skip 10): a
# default episode is 1,000 steps (the circle's 10 s, Reach's 4.5 s: 450), so gamma 0.98
# (a horizon of ~50 steps, 0.5 s) sees a crash coming long before it happens.
Delta4Track-Analytic-100Hz-v1: &delta4_sac
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  learning_rate: !!float 1e-3
  buffer_size: 300000
  batch_size: 256
  learning_starts: 2000
  gamma: 0.98
  tau: 0.02
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs: "dict(net_arch=[64, 64])"
Delta4Reach-Analytic-100Hz-v1: *delta4_sac
# the same on the other engines (slower per step than the analytic model)
Delta4Track-PyBullet-100Hz-v1: *delta4_sac
Delta4Reach-PyBullet-100Hz-v1: *delta4_sac
Delta4Track-MuJoCo-100Hz-v1: *delta4_sac
Delta4Reach-MuJoCo-100Hz-v1: *delta4_sac
