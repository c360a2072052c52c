"""Issue 19's stop scenarios on the three MCUs with the gravity-loaded plant: each stop ends
braked at standstill within 0.2 deg (``--brake real``) or in a powered hold within 0.5 deg
(``--brake none``, or a brake that cannot hold), no joint limit. The full table, v3 beside:
``scripts/stop_sag.py ... --markdown docs/stop-sag.md``; a subset here, every scenario under
``-m slow``."""

from __future__ import annotations

import dataclasses
import math

import pytest
from mcu_bench import KINDS, have_firmware_tools

from delta4_env.app.emulation.stop_cases import SCENARIOS, goal, run_scenario

pytestmark = pytest.mark.skipif(
    have_firmware_tools() is not None, reason=str(have_firmware_tools())
)
FAST = [
    "enable_silence",
    "stall_forever_rest",
    "stall_forever_moving",
    "streamer_killed_moving",
    "ref_jump_5deg",
    "estop_frame",
    "brake_too_weak",
]
SLOW = [pytest.param(s, marks=pytest.mark.slow) for s in SCENARIOS if s not in FAST]


@pytest.mark.parametrize("brake", ["real", "none"])
@pytest.mark.parametrize("scenario", FAST + SLOW)
@pytest.mark.parametrize("kind", KINDS)
def test_stop_meets_its_goal(kind: str, scenario: str, brake: str) -> None:
    r = dataclasses.asdict(run_scenario(scenario, kind, brake))
    r = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
    what, ok = goal(r)
    assert ok, f"{what}: {r}"
    assert not r["limit_reached"]
