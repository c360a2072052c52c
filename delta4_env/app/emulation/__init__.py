"""The MCU without hardware: the reference MCU (:mod:`.mcu`), the C firmware through cffi
(:mod:`.ccore`), its Thumb build under Unicorn (:mod:`.thumb`), the emulator that serves one of
them on a pseudo-terminal with a simulated robot behind it (:mod:`.emulator`), fault injection
on the link (:mod:`.faults`), and the firmware tooling (:mod:`.firmware_build`, :mod:`.elf`,
:mod:`.mailbox`, :mod:`.replay`). The host side is :mod:`delta4_env.backends.serial`."""
