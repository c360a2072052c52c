"""A minimal ELF32 little-endian reader: sections, symbols, loadable segments.

Enough to load the Thumb image into Unicorn (:mod:`.thumb`), find the mailbox and the entry
points by name, and report flash and RAM use (:mod:`.firmware_build`). No dependency.
"""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

SHF_ALLOC = 0x2
SHT_NOBITS = 8
SHT_SYMTAB = 2
PT_LOAD = 1


@dataclasses.dataclass(frozen=True)
class Section:
    name: str
    type: int
    flags: int
    addr: int
    offset: int
    size: int


@dataclasses.dataclass(frozen=True)
class Segment:
    vaddr: int
    paddr: int  # load address (flash for .data)
    data: bytes  # filesz bytes
    memsz: int


@dataclasses.dataclass(frozen=True)
class Elf:
    path: Path
    entry: int
    sections: tuple[Section, ...]
    segments: tuple[Segment, ...]
    symbols: dict[str, tuple[int, int]]  # name -> (value, size)

    def symbol(self, name: str) -> int:
        try:
            return self.symbols[name][0]
        except KeyError:
            raise KeyError(f"{self.path.name}: no symbol {name!r}") from None

    def alloc_sections(self) -> list[Section]:
        return [s for s in self.sections if s.flags & SHF_ALLOC and s.size]


def read_elf(path: str | Path) -> Elf:
    """Parse an ELF32 little-endian executable (what zig cc links for thumb-freestanding)."""
    path = Path(path)
    raw = path.read_bytes()
    if raw[:4] != b"\x7fELF" or raw[4] != 1 or raw[5] != 1:
        raise ValueError(f"{path}: not a 32-bit little-endian ELF file")
    (entry, phoff, shoff) = struct.unpack_from("<III", raw, 24)
    phentsize, phnum, shentsize, shnum, shstrndx = struct.unpack_from("<HHHHH", raw, 42)
    heads = [struct.unpack_from("<IIIIIIIIII", raw, shoff + i * shentsize) for i in range(shnum)]
    strtab = heads[shstrndx]

    def cstr(table_off: int, i: int) -> str:
        end = raw.index(b"\0", table_off + i)
        return raw[table_off + i : end].decode("ascii", "replace")

    sections = tuple(Section(cstr(strtab[4], h[0]), h[1], h[2], h[3], h[4], h[5]) for h in heads)
    symbols: dict[str, tuple[int, int]] = {}
    for h in heads:
        if h[1] != SHT_SYMTAB:
            continue
        link = heads[h[6]]
        for k in range(h[5] // 16):
            name, value, size, _info, _other, _shndx = struct.unpack_from(
                "<IIIBBH", raw, h[4] + 16 * k
            )
            if name:
                symbols[cstr(link[4], name)] = (value, size)
    segments = []
    for i in range(phnum):
        p_type, off, vaddr, paddr, filesz, memsz, _fl, _al = struct.unpack_from(
            "<IIIIIIII", raw, phoff + i * phentsize
        )
        if p_type == PT_LOAD:
            segments.append(Segment(vaddr, paddr, raw[off : off + filesz], memsz))
    return Elf(path, entry, sections, tuple(segments), symbols)


def memory_use(elf: Elf, flash_base: int = 0x08000000, ram_base: int = 0x20000000) -> dict:
    """Bytes of flash (code, constants, .data's initial values) and static RAM (.data, .bss)."""
    flash = ram = ccm = 0
    for s in elf.alloc_sections():
        in_ram = ram_base <= s.addr < ram_base + 0x100000
        if 0x10000000 <= s.addr < 0x10010000:
            ccm += s.size
        elif in_ram:
            ram += s.size
            if s.type != SHT_NOBITS:
                flash += s.size  # initial values are stored in flash
        elif flash_base <= s.addr < flash_base + 0x100000:
            flash += s.size
    return {"flash_bytes": flash, "ram_bytes": ram, "ccm_bytes": ccm}
