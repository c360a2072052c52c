"""Many delta4 episodes in one batch: the engine (:mod:`.engine`, the env's recipe for N robots
on the analytic model's kernel), its compiled loops (:mod:`.kernels`), the per-robot sensor
noise (:mod:`.noise`) and the Gymnasium vector env (:mod:`.env`)."""
