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
    """One line: CPU model and cores (or the GPU), torch version and threads, load."""
    device = torch.device(device)
    if device.type == "cuda":
        where = torch.cuda.get_device_name(device)
    else:
        where = f"{cpu_model()}, {os.cpu_count()} cores"
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return (
        f"{where}; torch {torch.__version__}, {torch.get_num_threads()} threads; "
        f"load average {load}"
    )


def peak_rss_mib() -> float:
    """Peak resident memory of this process so far, MiB (ru_maxrss)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
