"""The application layer: jobs built from the core, the baselines and the agents.

- :mod:`.episodes`: the one evaluation service (controllers x scenarios x seeds on a backend);
- :mod:`.benchmark`: the paper's experiment re-run (``delta4 benchmark``);
- :mod:`.studies`: studies on Ray Tune (robustness, gain tuning, multi-seed training);
- :mod:`.calibration`: the rig model fitted to the paper's rows (``delta4 calibrate``);
- :mod:`.emulation`: the MCU emulated on a pseudo-terminal and the firmware tooling
  (``delta4 hil``).

Nothing in :mod:`delta4_env` outside this package and :mod:`delta4_env.cli` imports it
(``lint-imports``; docs/architecture.md).
"""
