# SAC for the residual on top of SSMC (stable-baselines3 keyword arguments + our keys).
# The agent acts at 1 kHz / rate_divider; horizon_s sets gamma = exp(-agent_dt / horizon_s).
learning_rate: 0.0003
buffer_size: 200000
learning_starts: 2000
batch_size: 256
tau: 0.005
train_freq: 1
ent_coef: auto_0.05
target_entropy: -8.0
policy_kwargs:
  net_arch: [64, 64]
# ours
utd_ratio: 0.5  # gradient steps per transition: 8 per step of 16 analytic envs, 1 per step of 2 processes
horizon_s: 0.2
sync_weight: 4.0  # circle, seed 0, 30k steps: 0.0391 / 0.0298 deg against 0.0421 / 0.0307 with 1.0
reward_scale: 40.0  # x the mean step cost (deg^2 per joint, band 1 deg): 10 x the old sum over joints
reward_clip: 20.0
init_log_std: -1.0
torch_threads: 1
