"""The ``serial:PORT`` backend: the host side of the rig (docs/protocol.md).

- :mod:`.protocol`: framing, CRC-32, the message layout table and its schema hash, the parser;
- :mod:`.link`: the pyserial transport with deadlines (pyserial is imported on first use);
- :mod:`.channel`: request/reply over the link, sequence numbers, retries, counters;
- :mod:`.backend`: :class:`~.backend.SerialBackend` (lifecycle, real-time step, e-stop);
- :mod:`.approach`: the closed-loop move to an episode's start pose;
- :mod:`.onboard`: a law run on the MCU (reference streaming, REPORT supervision);
- :mod:`.diagnostics`, :mod:`.timing`: the link's counters and the host loop's pacing.

The MCU side (the reference MCU, the C and Thumb firmware, the emulator on a pseudo-terminal)
is tooling above the core: :mod:`delta4_env.app.emulation`.
"""
