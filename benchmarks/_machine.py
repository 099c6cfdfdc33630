"""The header every benchmark prints first, so that its figures can be read against the machine that gave them."""

from __future__ import annotations

import os
import platform

import torch


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else what :mod:`platform` knows)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def machine_header(dtype: str) -> str:
    """One line: CPU model and logical CPUs, torch version and CPU capability, dtype, threads, load average."""
    try:
        load = "load average {:.2f} {:.2f} {:.2f} (1/5/15 min)".format(*os.getloadavg())
    except (OSError, AttributeError):
        load = "load average unknown"
    threads = torch.get_num_threads()
    return (f"machine: {cpu_model()} ({os.cpu_count()} logical CPUs); torch {torch.__version__}, CPU capability "
            f"{torch.backends.cpu.get_cpu_capability()}; dtype {dtype}; {threads} thread{'s' if threads > 1 else ''}; "
            f"{load}")
