"""What every benchmark prints about the machine it ran on."""

from __future__ import annotations

import os
import platform
import resource

import torch


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine(device: torch.device | str = "cpu") -> str:
    """One line: CPU model and cores (and the GPU), torch version and threads."""
    device = torch.device(device)
    line = (
        f"{cpu_model()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{torch.get_num_threads()} torch threads"
    )
    if device.type == "cuda":
        line += f", GPU {torch.cuda.get_device_name(device)}"
    return line


def load_average() -> str:
    """The 1, 5 and 15 minute load averages, ``a/b/c``."""
    return "/".join(f"{v:.2f}" for v in os.getloadavg())


def peak_rss_mib() -> float:
    """Peak resident memory of this process so far, MiB (ru_maxrss)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
