"""The firmware build: zig from PyPI, the C constants against the Python reference, the images
(flash, RAM, VFP code), the mailbox layout, the Unicorn runner's instruction count."""

from __future__ import annotations

import ctypes
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcu_bench import have_firmware_tools

from delta4_env import description
from delta4_env.backends.serial import protocol as proto

pytestmark = pytest.mark.skipif(
    have_firmware_tools() is not None, reason=str(have_firmware_tools())
)

ROOT = Path(__file__).resolve().parents[1]
HEADER = ROOT / "firmware" / "core" / "d4_proto.h"


def _defines() -> dict[str, int]:
    out = {}
    for m in re.finditer(
        r"#define (D4_\w+) \(?(0x[0-9A-Fa-f]+|\d+)u?(?: << (\d+))?\)?", HEADER.read_text()
    ):
        value = int(m.group(2), 0)
        out[m.group(1)] = value << int(m.group(3)) if m.group(3) else value
    return out


def test_c_constants_match_the_python_reference() -> None:
    d = _defines()
    assert d["D4_PROTOCOL_VERSION"] == proto.PROTOCOL_VERSION
    assert d["D4_SCHEMA_HASH"] == proto.SCHEMA_HASH
    assert (d["D4_SYNC0"], d["D4_SYNC1"]) == tuple(proto.SYNC)
    assert d["D4_MAX_PAYLOAD"] == proto.MAX_PAYLOAD and d["D4_OVERHEAD"] == proto.OVERHEAD
    for t in proto.MsgType:
        assert d[f"D4_MSG_{t.name}"] == t, t.name
        assert d[f"D4_LEN_{t.name}"] == proto.PAYLOAD_SIZES[t], t.name
    for s in proto.McuState:
        assert d[f"D4_STATE_{s.name}"] == s
    for r in proto.Reply:
        assert d[f"D4_REPLY_{r.name}"] == r
    for f in proto.Fault:
        if f.name.startswith("DRIVE_ALARM_") and f.name != "DRIVE_ALARM_1":
            continue
        assert d[f"D4_FAULT_{f.name}"] == f, f.name


def test_build_command_prints_flash_and_ram() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "delta4_env.app.emulation.firmware_build", "--json"],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    res = json.loads(out.stdout)
    for name in ("thumb", "stm32f407"):
        use = res["memory"][name]
        print(name, use)
        assert 4000 < use["flash_bytes"] < 64 * 1024
        assert 1000 < use["ram_bytes"] < 32 * 1024
    assert Path(res["paths"]["stm32f407"]).with_suffix(".bin").stat().st_size > 4000
    assert Path(res["paths"]["host"]).stat().st_size > 0


def test_build_is_cached_by_source_hash() -> None:
    from delta4_env.app.emulation import firmware_build as fb

    first = fb.host_library()
    mtime = first.stat().st_mtime_ns
    assert fb.host_library() == first and first.stat().st_mtime_ns == mtime


def test_thumb_image_uses_the_fpu() -> None:
    """-mcpu=cortex_m4+vfp4d16sp: single-precision VFP instructions, no soft-float calls."""
    from delta4_env.app.emulation import firmware_build as fb
    from delta4_env.app.emulation.elf import read_elf

    for path in (fb.thumb_image(), fb.stm32_image()):
        elf = read_elf(path)
        assert not [s for s in elf.symbols if s.startswith("__aeabi_f")], path.name
        text = next(s for s in elf.sections if s.name == ".text")
        code = path.read_bytes()[text.offset : text.offset + text.size]
        vfp = 0
        for i in range(0, len(code) - 3, 2):
            hw1 = code[i] | code[i + 1] << 8
            hw2 = code[i + 2] | code[i + 3] << 8
            if hw1 & 0xEF00 == 0xEE00 and hw2 & 0x0E00 == 0x0A00:  # CDP/MRC on cp10: VFP
                vfp += 1
        assert vfp > 10, path.name


def test_stm32_constants_come_from_the_description() -> None:
    from delta4_env.app.emulation.mailbox import config_header

    text = config_header()
    desc = description.load()
    clamp = float(ctypes.c_float(desc.command_full_scale_torque).value)
    assert f"{clamp!r}f" in text  # the clamp: command_full_scale_torque
    assert "16000u" in text  # encoder timers at the paper-rig model's resolution
    assert f"0x{proto.SCHEMA_HASH:08X}u" in text


def test_count_thumb() -> None:
    from delta4_env.app.emulation.thumb import count_thumb

    # movs r0, #1 (16-bit); bl (32-bit); vadd.f32 (32-bit); bx lr (16-bit)
    code = bytes.fromhex("012000f000f830ee010a7047")
    assert count_thumb(code) == 4


def test_thumb_tick_instructions_within_the_f407_budget() -> None:
    """The worst 1 kHz tick of a rough session, Thumb instructions, against 168,000 cycles."""
    from delta4_env.app.emulation.mcu import McuConfig
    from delta4_env.app.emulation.replay import session
    from delta4_env.app.emulation.thumb import F407_CYCLES_PER_MS, ThumbMcu

    cfg = McuConfig.from_description(description.load(), timer_counts_per_rev=16000)
    events, _ = session(cfg, 2000, seed=3)
    mcu = ThumbMcu(cfg, count_instructions=True)
    worst_tick = worst_rx = 0
    for ev in events:
        if ev.kind == "T":
            mcu.tick(ev.now_us, ev.timer, ev.inputs)
            worst_tick = max(worst_tick, mcu.instructions_last)
        elif ev.kind == "R":
            mcu.receive(ev.data, ev.now_us)
            worst_rx = max(worst_rx, mcu.instructions_last)
    print(f"worst tick {worst_tick} instructions, worst receive call {worst_rx}")
    assert 100 < worst_tick < F407_CYCLES_PER_MS // 20


def test_thumb_tick_instructions_with_ssmc_on_board() -> None:
    """1.5 s of the circle with SSMC running on the Thumb build (every tick takes the same path:
    10 s measured 2323 instructions on every tick): the worst tick, instructions, against the
    F407's 168,000 cycles per 1 ms tick."""
    import baselines
    from delta4_env import trajectories
    from delta4_env.app.emulation.mcu import McuConfig
    from delta4_env.app.emulation.thumb import F407_CYCLES_PER_MS, ThumbMcu
    from delta4_env.backends.serial.law import law_params_from_controller
    from delta4_env.backends.serial.protocol import MsgType as M
    from delta4_env.backends.serial.protocol import encode, host_parser

    desc = description.load()
    cfg = McuConfig.from_description(desc, timer_counts_per_rev=16000, brake=False)
    ref = trajectories.joint_reference(desc, trajectories.resolve("circle"), 1.5, 1e-3)
    mcu = ThumbMcu(cfg, count_instructions=True)
    seq = iter(range(1, 10**6))
    p = law_params_from_controller(baselines.make("ssmc", dt=1e-3))
    mcu.tick(0, cfg.timer_counts(ref.q[0]), 0)
    mcu.tick(1000, cfg.timer_counts(ref.q[0]), 0)
    hello = encode(
        M.HELLO, next(seq), version=cfg.version, schema_hash=cfg.schema_hash, control_period_us=1000
    )
    law = encode(
        M.LAW,
        next(seq),
        law=int(p.law),
        time_unit=p.time_unit,
        boundary_layer=p.boundary_layer,
        residual_limit=0.0,
        gains=p.flat(),
    )

    def sample(k: int) -> bytes:  # sample 0 at rest at the start (v4's first sample), then k-1
        j = max(0, k - 1)
        z = [0.0] * 4
        return encode(
            M.REFERENCE,
            next(seq),
            index=k,
            q=ref.q[j].tolist(),
            dq=ref.dq[j].tolist() if k else z,
            ddq=ref.ddq[j].tolist() if k else z,
        )

    enable = encode(M.ENABLE, next(seq), gravity=[0.0] * 4)
    mcu.receive(hello + enable + law, 1100)
    mcu.receive(b"".join(sample(k) for k in range(100)), 1200)
    out = mcu.receive(encode(M.RUN, next(seq), run=1, report_every=1, hold_periods=5), 1300)
    assert host_parser().feed(out)[-1].reply == 0
    worst = total = 0
    reports = 0
    rng = np.random.default_rng(0)
    for k in range(ref.steps):
        if k + 100 <= ref.steps:
            mcu.receive(sample(k + 100), 2000 + 1000 * k + 500)
        q = ref.q[k] + np.radians(0.1) * rng.standard_normal(4) * 0.2
        out = mcu.tick(2000 + 1000 * (k + 1), cfg.timer_counts(q), 0)
        reports += out.count(bytes([0xA5, 0x5A, 67, 0x83]))
        worst = max(worst, mcu.instructions_last)
        total += mcu.instructions_last
    print(
        f"SSMC on board: worst tick {worst} Thumb instructions, mean {total / ref.steps:.0f}, "
        f"against {F407_CYCLES_PER_MS} cycles per tick ({reports} reports)"
    )
    assert reports == ref.steps and worst < F407_CYCLES_PER_MS // 20
