"""The firmware targets: QEMU's MPS2 boards for three Cortex-M cores, and the host."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Target:
    """One target of ``furutagen firmware --target NAME``.

    ``cpu_flags`` are the compiler's; ``flash``/``ram`` are (origin, length, name) of the memory
    the linker script places code and data in; ``machine`` is QEMU's board (None: the host).
    """

    name: str
    description: str
    cpu_flags: str
    machine: str | None
    flash: tuple[int, int, str] | None
    ram: tuple[int, int, str] | None
    clock_hz: float          # the clock the budget check assumes (a typical part with this core)

    @property
    def is_host(self) -> bool:
        return self.machine is None


_MB = 1 << 20
TARGETS = {
    "cortex-m4f": Target("cortex-m4f", "Arm Cortex-M4 with single-precision FPU (FPv4-SP)",
                         "-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard", "mps2-an386",
                         (0x00000000, 4 * _MB, "ZBT SSRAM1"), (0x20000000, 4 * _MB, "ZBT SSRAM2/3"), 80e6),
    "cortex-m7": Target("cortex-m7", "Arm Cortex-M7, single-precision FPU (FPv5-SP)",
                        "-mcpu=cortex-m7 -mthumb -mfpu=fpv5-sp-d16 -mfloat-abi=hard", "mps2-an500",
                        (0x00000000, 4 * _MB, "ZBT SSRAM1"), (0x20000000, 4 * _MB, "ZBT SSRAM2/3"), 216e6),
    "cortex-m33": Target("cortex-m33", "Arm Cortex-M33 (Armv8-M mainline, secure state), FPv5-SP",
                         "-mcpu=cortex-m33 -mthumb -mfpu=fpv5-sp-d16 -mfloat-abi=hard", "mps2-an505",
                         (0x10000000, 4 * _MB, "ZBT SSRAM1 (secure alias)"),
                         (0x38000000, 4 * _MB, "ZBT SSRAM2/3 (secure alias)"), 100e6),
    "host": Target("host", "this computer (gcc): the same files compiled for the host", "", None, None, None, 0.0),
}


def get_target(name: str) -> Target:
    from furutagen.core.errors import InputError

    if name not in TARGETS:
        raise InputError(f"unknown --target {name!r}; choose from {', '.join(TARGETS)}")
    return TARGETS[name]
