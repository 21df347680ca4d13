"""The study's published numbers that this package compares itself with.

Source: Ackernley, Casse, Cristoforetti, "Proton path neural network" study, section
"Execution time comparison" (label ``sec:times``): the time to estimate the paths of
1.6 M tracks on the CPU of an Azure Standard NC6 machine, mean +- spread over 10
repeats, for PPNN (PyTorch) and the optimised most-likely-path estimator (McAllister
et al. 2009, ported to numpy).  Times in seconds (``_s``).
"""

from __future__ import annotations

__all__ = [
    "TIMING_SECTION",
    "TIMING_N_TRACKS",
    "TIMING_REPEATS",
    "TIMING_MACHINE",
    "PPNN_TIME_s",
    "PPNN_TIME_ERR_s",
    "MLP_OPTIMISED_TIME_s",
    "MLP_OPTIMISED_TIME_ERR_s",
]

#: label of the study's section that publishes the timings
TIMING_SECTION: str = "sec:times"
#: tracks per timed call (sec:times)
TIMING_N_TRACKS: int = 1_600_000
#: timed repeats behind each mean +- spread (sec:times)
TIMING_REPEATS: int = 10
#: the machine the study timed on (sec:times)
TIMING_MACHINE: str = "Azure Standard NC6 (CPU)"
#: PPNN (PyTorch) on 1.6 M tracks, s: mean and spread over 10 repeats (sec:times)
PPNN_TIME_s: float = 0.47
PPNN_TIME_ERR_s: float = 0.01
#: optimised MLP (McAllister et al. 2009, numpy) on 1.6 M tracks, s: mean and spread (sec:times)
MLP_OPTIMISED_TIME_s: float = 7.11
MLP_OPTIMISED_TIME_ERR_s: float = 0.08
