#!/usr/bin/env python
"""Fuzz the frame parser: valid frames interleaved with garbage and damaged frames.

Builds a stream of at least ``--bytes`` bytes from random valid frames (every message type,
random field values), random garbage (some of it seeded with SYNC bytes and plausible headers),
corrupted copies of valid frames (random byte changes, bit flips) and truncated frames; feeds it
to :class:`delta4_env.backends.serial.protocol.Parser` in random chunk sizes, then checks:

- crashes: exceptions raised by the parser or the decoder (must be 0);
- accepted_corrupt: accepted frames not byte-identical to a frame some sender encoded (must be 0);
- recovered: valid frames delivered, in order. The one way to lose a valid frame is a damaged
  frame just before it that lost its tail, when the valid frame's first byte(s) happen to equal
  the missing ones: the damaged frame is then completed (intact, so not corrupt) and costs the
  next frame its SYNC byte. Such losses are counted apart; any other loss fails the run.

With ``--mcu python|c|thumb`` the same kind of stream (host -> MCU messages valid, everything
else garbage to the MCU) goes through an MCU's own receiver, in random chunks: the MCU must
answer exactly the frames the reference parser accepted (one reply each, echoing their SEQ, in
order), count the same bad frames, and never crash.

Exit status 0 when all hold. ``--json`` prints the figures as JSON.

    python scripts/fuzz_protocol.py --bytes 1000000 --seed 1
    python scripts/fuzz_protocol.py --bytes 1000000 --mcu thumb --json
"""

from __future__ import annotations

import argparse
import json
import random
import struct
import sys
import time

from delta4_env.backends.serial import protocol as proto


def random_message(rng: random.Random, seq: int, types: list[int] | None = None) -> bytes:
    t = rng.choice(types or sorted(proto.LAYOUT))
    values: dict[str, object] = {}
    for f in proto.LAYOUT[t].fields:
        if f.code == "s":  # a byte string (HELLO_ACK's plant_label)
            values[f.name] = rng.randbytes(f.count)
            continue
        items = []
        for _ in range(f.count):
            if f.code == "f":
                (x,) = struct.unpack("<f", rng.randbytes(4))  # any bit pattern, NaNs included
                items.append(x)
            else:
                size = struct.calcsize(f.code)
                lo = -(2 ** (8 * size - 1)) if f.code.islower() else 0
                items.append(rng.randrange(lo, lo + 2 ** (8 * size)))
        values[f.name] = items if f.count > 1 else items[0]
    return proto.encode(t, seq, **values)


def garbage(rng: random.Random) -> bytes:
    kind = rng.random()
    n = rng.randrange(1, 80)
    data = bytearray(rng.randbytes(n))
    if kind < 0.3:  # plant SYNC bytes
        for _ in range(rng.randrange(1, 4)):
            i = rng.randrange(n)
            data[i : i + 2] = proto.SYNC
    elif kind < 0.5:  # SYNC + a header that is valid for its type: the parser waits for it
        t = rng.choice(sorted(proto.PAYLOAD_SIZES))
        data[0:0] = proto.SYNC + proto.HEADER.pack(proto.PAYLOAD_SIZES[t], t, rng.randrange(65536))
    return bytes(data)


def damaged(rng: random.Random, frame: bytes) -> bytes:
    kind = rng.random()
    b = bytearray(frame)
    if kind < 0.4:  # 1..4 random bytes changed
        for i in rng.sample(range(len(b)), rng.randrange(1, min(5, len(b)))):
            b[i] ^= rng.randrange(1, 256)
    elif kind < 0.7:  # 1..3 bit flips
        for bit in rng.sample(range(8 * len(b)), rng.randrange(1, 4)):
            b[bit // 8] ^= 1 << (bit % 8)
    elif kind < 0.85:  # truncated
        del b[rng.randrange(1, len(b)) :]
    else:  # a byte dropped
        del b[rng.randrange(len(b))]
    return bytes(b)


def build(rng: random.Random, total: int, types: list[int] | None = None):
    """(pieces, indices of the valid frames, damaged index -> original, garbage runs)."""
    pieces: list[bytes] = []
    valid: list[int] = []  # piece indices of the valid frames
    originals: dict[int, bytes] = {}  # piece index of a damaged frame -> the frame before damage
    n_garbage = size = seq = 0
    while size < total:
        r = rng.random()
        if r < 0.45:
            seq += 1
            piece = random_message(rng, seq, types)
            valid.append(len(pieces))
        elif r < 0.75:
            piece = garbage(rng)
            n_garbage += 1
        else:
            seq += 1
            original = random_message(rng, seq, types)
            originals[len(pieces)] = original
            piece = damaged(rng, original)
        pieces.append(piece)
        size += len(piece)
    return pieces, valid, originals, n_garbage


def run(total: int, seed: int) -> dict[str, object]:
    rng = random.Random(seed)
    pieces, valid, originals, n_garbage = build(rng, total)
    stream = b"".join(pieces)

    parser = proto.Parser()
    accepted: list[bytes] = []
    crashes = 0
    t0 = time.perf_counter()
    pos = 0
    while pos < len(stream):
        step = rng.choice((1, 2, 7, 26, 64, 333, 4096))
        try:
            for f in parser.feed_raw(stream[pos : pos + step]):
                proto.decode(f.type, f.seq, f.payload)
                accepted.append(f.raw)
        except Exception:  # any exception is a crash of the parser
            crashes += 1
            parser = proto.Parser()
        pos += step
    elapsed = time.perf_counter() - t0

    # Align the accepted frames, in stream order, with what the senders encoded (valid frames
    # and the originals of the damaged ones). Positional, so frames repeated after the u16
    # sequence number wraps (an empty-payload type with the same SEQ) cannot be confused.
    cands = sorted([(i, pieces[i]) for i in valid] + list(originals.items()))
    matched: set[int] = set()
    accepted_corrupt = 0
    ptr = 0
    for a in accepted:
        for j in range(ptr, min(ptr + 64, len(cands))):
            if cands[j][1] == a:
                matched.add(cands[j][0])
                ptr = j + 1
                break
        else:  # not byte-identical to anything a sender encoded near here
            accepted_corrupt += 1
    # A damaged frame that lost its tail can be completed by the next bytes when they happen to
    # equal the missing ones (the next frame's SYNC byte 0xA5 ...): the receiver then gets that
    # frame intact and loses the next one. Content-correct, and no more frames lost than the
    # damage itself cost; counted apart, and every lost valid frame must be explained by one.
    repaired = sum(1 for i in originals if i in matched)
    lost = [i for i in valid if i not in matched]
    unexplained = [i for i in lost if (i - 1) not in matched or (i - 1) not in originals]
    recovered = len(valid) - len(lost)
    in_order = True  # by construction of the alignment
    return {
        "bytes": len(stream),
        "seed": seed,
        "valid_frames": len(valid),
        "damaged_frames": len(originals),
        "garbage_runs": n_garbage,
        "accepted": len(accepted),
        "recovered": recovered,
        "recovered_in_order": in_order,
        "accepted_corrupt": accepted_corrupt,
        "crashes": crashes,
        "damaged_completed_by_next_bytes": repaired,
        "valid_lost_to_completed_neighbour": len(lost) - len(unexplained),
        "valid_lost_unexplained": len(unexplained),
        "crc_errors": parser.stats.crc_errors,
        "header_errors": parser.stats.header_errors,
        "parse_seconds": round(elapsed, 3),
        "parse_MB_per_s": round(len(stream) / elapsed / 1e6, 2),
    }


def run_mcu(kind: str, total: int, seed: int) -> dict[str, object]:
    """The stream through an MCU's receiver (python, c or thumb); see the module doc."""
    from delta4_env import description
    from delta4_env.app.emulation.mcu import McuConfig
    from delta4_env.app.emulation.mcu_select import make_mcu

    rng = random.Random(seed)
    host_types = [int(t) for t in proto.LAYOUT if t < 0x80]
    pieces, valid, originals, n_garbage = build(rng, total, host_types)
    stream = b"".join(pieces)
    reference = proto.mcu_parser()
    expected = reference.feed_raw(stream)
    valid_set = {pieces[i] for i in valid}
    encoded_damaged = set(originals.values())
    mcu = make_mcu(kind, McuConfig.from_description(description.load()))
    replies = proto.host_parser()
    got: list[proto.Message] = []
    crashes = 0
    t0 = time.perf_counter()
    pos = 0
    now_us = 0
    while pos < len(stream):
        step = rng.choice((1, 2, 7, 26, 64, 333, 4096))
        now_us += 37
        try:
            got += replies.feed(mcu.receive(stream[pos : pos + step], now_us))
        except Exception:  # any exception is a crash of the MCU's receiver
            crashes += 1
        pos += step
    elapsed = time.perf_counter() - t0
    status = mcu.status()
    mcu.close()
    unanswered = (proto.MsgType.REFERENCE, proto.MsgType.RESIDUAL)  # section 16: no reply
    want = [(f.seq, f.type == proto.MsgType.HELLO) for f in expected if f.type not in unanswered]
    have = [(m.echo_seq, m.type == proto.MsgType.HELLO_ACK) for m in got]
    mismatched = sum(a != b for a, b in zip(want, have, strict=False)) + abs(len(want) - len(have))
    return {
        "mcu": kind,
        "bytes": len(stream),
        "seed": seed,
        "valid_frames": len(valid),
        "garbage_runs": n_garbage,
        "reference_accepted": len(expected),
        "valid_recovered": sum(1 for f in expected if f.raw in valid_set),
        # accepted frames byte-identical to nothing a sender encoded (a damaged frame completed
        # by the next bytes is an intact copy of its original: not corrupt, see above)
        "accepted_corrupt": sum(
            1 for f in expected if f.raw not in valid_set and f.raw not in encoded_damaged
        ),
        "mcu_frames_rx": status.frames_rx,
        "mcu_replies": len(got),
        "replies_not_matching_reference": mismatched,
        "mcu_bad_frames": status.rx_bad_frames,
        "reference_bad_frames": reference.stats.bad_frames,
        "crashes": crashes,
        "parse_seconds": round(elapsed, 3),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bytes", type=int, default=1_000_000, help="stream length (default 1e6)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--mcu", choices=("python", "c", "thumb"), help="fuzz an MCU's receiver")
    args = ap.parse_args(argv)
    if args.mcu:
        res = run_mcu(args.mcu, args.bytes, args.seed)
        ok = (
            res["crashes"] == 0
            and res["accepted_corrupt"] == 0
            and res["replies_not_matching_reference"] == 0
            and res["mcu_frames_rx"] == res["reference_accepted"]
            and res["mcu_bad_frames"] == res["reference_bad_frames"]
        )
    else:
        res = run(args.bytes, args.seed)
        ok = (
            res["crashes"] == 0
            and res["accepted_corrupt"] == 0
            and res["valid_lost_unexplained"] == 0
            and res["recovered_in_order"]
        )
    res["ok"] = ok
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:>20}: {v}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
