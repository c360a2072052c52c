"""``python -m delta4_env.backends.analytic``: time one backend step and a batch of 256."""

from delta4_env.backends.analytic.backend import benchmark

for _method in ("euler", "ros2"):
    _r = benchmark(integrator=_method)
    print(
        f"{_method}: one AnalyticBackend.step {_r['single_step_us']:.2f} us, "
        f"AnalyticBatch N=256 {_r['batch_robot_steps_per_s']:.3g} robot-steps/s"
    )
