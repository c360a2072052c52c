# TD3 for the residual on top of SSMC (stable-baselines3 keyword arguments + our keys).
learning_rate: 0.0003
buffer_size: 200000
learning_starts: 2000
batch_size: 256
tau: 0.005
train_freq: 1
gradient_steps: 1
policy_delay: 2
target_policy_noise: 0.1
target_noise_clip: 0.3
policy_kwargs:
  net_arch: [64, 64]
# ours
horizon_s: 0.2
reward_scale: 40.0  # x the mean step cost (deg^2 per joint, band 1 deg): 10 x the old sum over joints
reward_clip: 20.0
action_noise_std: 0.15
torch_threads: 1
