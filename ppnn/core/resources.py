"""Process resources: peak resident memory (for benchmarks and streaming statistics)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["peak_rss_MB"]


def peak_rss_MB() -> dict[str, float]:
    """This process's peak resident memory: VmHWM (/proc/self/status) and ru_maxrss, MB."""
    import resource

    out = {"ru_maxrss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                out["VmHWM_MB"] = int(line.split()[1]) / 1024.0
    except OSError:  # pragma: no cover
        pass
    return out
