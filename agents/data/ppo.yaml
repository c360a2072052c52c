# PPO for the residual on top of SSMC (stable-baselines3 keyword arguments + our keys).
learning_rate: 0.0003
n_steps: 1000
batch_size: 250
n_epochs: 10
gae_lambda: 0.95
clip_range: 0.2
ent_coef: 0.0
vf_coef: 0.5
max_grad_norm: 0.5
policy_kwargs:
  net_arch:
    pi: [64, 64]
    vf: [64, 64]
  log_std_init: -1.0
# ours
horizon_s: 0.2
reward_scale: 40.0  # x the mean step cost (deg^2 per joint, band 1 deg): 10 x the old sum over joints
reward_clip: 20.0
torch_threads: 1
