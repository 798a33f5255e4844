"""Where the kernel runs its unbound work, tty input among it: the IMU's bytes pass through it.

A serial device's bytes reach the reader only after a kernel worker has moved them
from the driver's buffer to the line discipline (``flush_to_ldisc``). Traced on
this VM, that worker sat 60-90 ms on the run queue of the CPU that perception
kept busy, and the IMU reader with it; once in three minute-long runs the IMU
went 250 ms without a sample, a hold. Unbound work belongs on a CPU perception
leaves free: there the SCHED_FIFO loop still preempts it, and nothing else delays it.
"""

from __future__ import annotations

from pathlib import Path

CPUMASK = Path("/sys/devices/virtual/workqueue/cpumask")


def parse_cpumask(text: str) -> set[int]:
    """CPUs of a kernel hex mask ("3", "ff,ffffffff")."""
    digits = text.strip().replace(",", "")
    try:
        value = int(digits, 16)
    except ValueError:
        raise ValueError(f"not a CPU mask: {text!r}") from None
    return {cpu for cpu in range(value.bit_length()) if value >> cpu & 1}


def format_cpumask(cpus: set[int]) -> str:
    if not cpus or min(cpus) < 0:
        raise ValueError(f"a CPU mask needs CPUs numbered from 0, got {sorted(cpus)}")
    return format(sum(1 << cpu for cpu in cpus), "x")


def unbound_cpus(path: Path = CPUMASK) -> set[int] | None:
    """The CPUs unbound kernel work may run on, or None where the kernel does not say."""
    try:
        return parse_cpumask(path.read_text())
    except (OSError, ValueError):
        return None


def free_cpus(perception_cpu: int, machine_cpus: int) -> set[int]:
    """The CPUs where unbound kernel work belongs: every one but perception's."""
    return set(range(machine_cpus)) - {perception_cpu}


def note(perception_cpu: int, cpus: set[int] | None, machine_cpus: int) -> str | None:
    """A line for the log when unbound kernel work may run on perception's CPU (``cpus`` from :func:`unbound_cpus`)."""
    if perception_cpu < 0 or cpus is None or perception_cpu not in cpus:
        return None
    others = free_cpus(perception_cpu, machine_cpus)
    advice = f"; write {format_cpumask(others)} to {CPUMASK}" if others else ""
    return (f"unbound kernel work (tty input: the IMU's bytes) may run on CPU {perception_cpu}, which perception "
            f"keeps busy, and wait there for tens of ms{advice}")
