"""The hardware side: wire protocol, serial host adapter, MCU emulator, fault injection.

- :mod:`.protocol`: framing, CRC-32, the message layout table and its schema hash, the parser;
- :mod:`.link`: the pyserial transport with deadlines;
- :mod:`.host`: :class:`SerialBackend`, the ``serial:PORT`` backend (lifecycle, real-time step);
- :mod:`.mcu`: the firmware's state machine (watchdog, e-stop latch, faults), pure logic;
- :mod:`.emulator`: that state machine on a pseudo-terminal with a simulated robot behind it;
- :mod:`.faults`: dropped bytes, corrupted frames and latency on the emulated link;
- :mod:`.toy_plant`: a double-integrator plant for tests.

The wire protocol is specified in ``docs/protocol.md``; bring-up in ``docs/hardware-bringup.md``.
"""

from __future__ import annotations

from typing import Any

_LAZY = {
    "SerialBackend": "delta4_env.hardware.host",
    "Lifecycle": "delta4_env.hardware.host",
    "Emulator": "delta4_env.hardware.emulator",
    "FaultConfig": "delta4_env.hardware.faults",
    "DoubleIntegratorBackend": "delta4_env.hardware.toy_plant",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    """Import on first use, so that the protocol and the emulator do not need pyserial."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
