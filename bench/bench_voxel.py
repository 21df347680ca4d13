"""Voxel transport: speed against the slab transport, stepping modes, validation numbers.

Writes ``bench/results/voxel.json``::

    .venv/bin/python bench/bench_voxel.py [--protons 100000] [--repeats 3] [--out bench/results/voxel.json]

* speed: the slab simulator (200 mm water, 1 mm planes) and the voxel transport on the
  same water box (1 mm voxels), on the half-water/half-bone box and on the CTP404-like
  CT phantom (0.5 mm voxels, a parallel field, the entrance and exit planes only, 1 mm
  steps) - repeats interleaved so that the machine's load hits all alike;
* stepping: an interface across the beam between two scoring planes (the slab simulator,
  which stops on every face, is the exact reference), the step length in homogeneous
  water, and a pencil on the lateral water/bone interface of the half box;
* validation: exit statistics of the voxel water box against the slab simulator and of
  each half of the half box (15 mm from the interface) against the homogeneous slab.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np

from ppnn.io.atomic import write_json_atomic
from ppnn.sim.phantom import Phantom, Slab, water_phantom
from ppnn.sim.transport import SimulationConfig, simulate
from ppnn.sim.voxel_phantom import Box, VoxelPhantom, load_phantom
from ppnn.sim.voxel_transport import VoxelSimulationConfig, simulate_voxel

BONE = "G4_BONE_CORTICAL_ICRP"


def water_box() -> VoxelPhantom:
    return VoxelPhantom("water_box", 200.0, 1.0, "G4_WATER", (), x_range_mm=(-50, 50), y_range_mm=(-50, 50))


def half_box(thickness: float = 100.0, voxel: float = 1.0) -> VoxelPhantom:
    return VoxelPhantom("half_water_half_bone", thickness, voxel, "G4_WATER",
                        (Box(BONE, (50, 0, thickness / 2), (100, math.inf, thickness)),), x_range_mm=(-100, 100))


def stats(ts, x0: float = 0.0) -> dict:
    e = ts.energy_out_MeV.astype(np.float64)
    th = ts.theta_out_rad.astype(np.float64)
    x = ts.x_mm[:, -1].astype(np.float64) - x0
    n = e.size
    return {"n": int(n), "energy_mean_MeV": e.mean(), "energy_mean_err_MeV": e.std() / math.sqrt(n),
            "energy_sd_MeV": e.std(), "energy_sd_err_MeV": e.std() / math.sqrt(2 * n),
            "theta_sd_mrad": 1e3 * th.std(), "theta_sd_err_mrad": 1e3 * th.std() / math.sqrt(2 * n),
            "x_sd_mm": x.std(), "x_sd_err_mm": x.std() / math.sqrt(2 * n)}  # fmt: skip


def timed(fn):
    t = time.perf_counter()
    r = fn()
    return r, time.perf_counter() - t


def _speed(n: int, repeats: int) -> tuple[dict, dict]:
    """Protons per second of the slab and voxel simulators (fastest of ``repeats`` interleaved runs) and their ratios."""
    ctp = load_phantom("ctp404")
    runs = {
        "slab_water200_planes1mm": lambda: simulate(SimulationConfig(water_phantom(200.0), 200.0, "em", n, 1)),
        "voxel_water200_planes1mm": lambda: simulate_voxel(VoxelSimulationConfig(water_box(), 200.0, "em", n, 1)),
        "slab_water200_planes200mm": lambda: simulate(SimulationConfig(water_phantom(200.0), 200.0, "em", n, 1,
                                                                        plane_spacing_mm=200.0)),
        "voxel_water200_2planes_step1mm": lambda: simulate_voxel(VoxelSimulationConfig(
            water_box(), 200.0, "em", n, 1, plane_spacing_mm=200.0)),
        "voxel_ctp404_2planes_step1mm_field": lambda: simulate_voxel(VoxelSimulationConfig(
            ctp, 200.0, "em", n, 1, angle_rad=0.3, beam="field", field_x_mm=(-80.0, 80.0),
            plane_spacing_mm=200.0)),
        "voxel_ctp404_2planes_step1mm_field_full": lambda: simulate_voxel(VoxelSimulationConfig(
            ctp, 200.0, "full", n, 1, angle_rad=0.3, beam="field", field_x_mm=(-80.0, 80.0),
            plane_spacing_mm=200.0)),
    }  # fmt: skip
    for fn in runs.values():  # compile (numba cache) and warm up
        simulate_voxel(VoxelSimulationConfig(water_box(), 200.0, "full", 2000, 9))
        break
    times: dict[str, list[float]] = {k: [] for k in runs}
    steps: dict[str, float] = {}
    for _ in range(repeats):
        for k, fn in runs.items():
            ts, dt = timed(fn)
            times[k].append(dt)
            if "mean_steps_per_proton" in ts.meta.extra:
                steps[k] = ts.meta.extra["mean_steps_per_proton"]
    # the machine is shared: the fastest of the interleaved repeats is the least disturbed one
    speed = {k: {"min_s": float(np.min(v)), "median_s": float(np.median(v)), "times_s": v,
                 "protons_per_s": n / float(np.min(v)),
                 **({"mean_steps_per_proton": steps[k]} if k in steps else {})} for k, v in times.items()}
    ratio = {
        "voxel_over_slab_water_1mm_planes": speed["voxel_water200_planes1mm"]["min_s"]
        / speed["slab_water200_planes1mm"]["min_s"],
        "ctp404_imaging_over_slab_water_1mm_planes": speed["voxel_ctp404_2planes_step1mm_field"]["min_s"]
        / speed["slab_water200_planes1mm"]["min_s"],
        "ctp404_imaging_full_over_slab_water_1mm_planes": speed["voxel_ctp404_2planes_step1mm_field_full"]["min_s"]
        / speed["slab_water200_planes1mm"]["min_s"],
    }

    return speed, ratio


def _stepping(n: int) -> dict:
    """The voxel stepping modes against the exact slab reference (interface across the beam, step length, lateral interface)."""
    # --- stepping modes (0.5 mm voxels)
    # (a) an interface across the beam between two planes (water / bone at z = 40.25 mm, bone / water at
    #     60.25 mm): the slab simulator stops on both faces, so it is the exact reference here
    stack = Phantom((Slab("G4_WATER", 40.25), Slab(BONE, 20.0), Slab("G4_WATER", 139.75)))
    vstack = VoxelPhantom("stack_between_planes", 200.0, 0.25, "G4_WATER",
                          (Box(BONE, (0, 0, 50.25), (math.inf, math.inf, 20.0)),), x_range_mm=(-20, 20))
    ns = max(20_000, n // 2)
    ref_ts, ref_dt = timed(lambda: simulate(SimulationConfig(stack, 200.0, "em", ns, 5)))
    ref = {"seconds": ref_dt, **stats(ref_ts)}
    modes = {"boundary_step1mm": ("boundary", 1.0), "every-face_step1mm": ("every-face", 1.0),
             "step-limit_0.125mm(half_voxel)": ("step-limit", 0.125), "step-limit_1mm": ("step-limit", 1.0)}
    across = {"slab_reference": ref}
    for k, (mode, ms) in modes.items():
        ts, dt = timed(lambda: simulate_voxel(VoxelSimulationConfig(vstack, 200.0, "em", ns, 5, stepping=mode,
                                                                    max_step_mm=ms)))
        v = {"stepping": mode, "max_step_mm": ms, "seconds": dt,
             "mean_steps_per_proton": ts.meta.extra["mean_steps_per_proton"], **stats(ts)}
        v["energy_mean_minus_slab_MeV"] = v["energy_mean_MeV"] - ref["energy_mean_MeV"]
        v["energy_mean_minus_slab_sigma"] = v["energy_mean_minus_slab_MeV"] / math.hypot(
            v["energy_mean_err_MeV"], ref["energy_mean_err_MeV"])
        v["identical_to_slab"] = bool(ts.n_tracks == ref_ts.n_tracks
                                      and np.array_equal(ts.energy_out_MeV, ref_ts.energy_out_MeV))
        across[k] = v
    # (b) the step length itself in homogeneous water (100 mm, step-limit mode): the slab kernel's Gaussian
    #     straggling with its no-energy-gain clamp is built for steps where S s >> sqrt(kappa s)
    wat = VoxelPhantom("water100", 100.0, 0.5, "G4_WATER", (), x_range_mm=(-100, 100))
    step_len = {}
    for ms in (0.1, 0.25, 0.5, 1.0):
        ts, dt = timed(lambda: simulate_voxel(VoxelSimulationConfig(wat, 200.0, "em", ns, 5, stepping="step-limit",
                                                                    max_step_mm=ms, plane_spacing_mm=100.0)))
        step_len[f"{ms}mm"] = {"seconds": dt, "mean_steps_per_proton": ts.meta.extra["mean_steps_per_proton"],
                               **stats(ts)}
    # (c) a pencil on the lateral water/bone interface of the half box (glancing crossings)
    half = half_box(100.0, 0.5)
    lateral = {}
    for k, (mode, ms) in {"boundary_step1mm": ("boundary", 1.0), "step-limit_1mm": ("step-limit", 1.0),
                          "step-limit_0.25mm(half_voxel)": ("step-limit", 0.25)}.items():
        ts, dt = timed(lambda: simulate_voxel(VoxelSimulationConfig(half, 200.0, "em", ns, 5, stepping=mode,
                                                                    max_step_mm=ms, plane_spacing_mm=100.0)))
        lateral[k] = {"seconds": dt, "mean_steps_per_proton": ts.meta.extra["mean_steps_per_proton"], **stats(ts)}
    stepping = {"interface_across_beam": across, "step_length_in_water": step_len, "lateral_interface": lateral}

    return stepping


def _validation(n: int) -> dict:
    """The voxel transport against the slab transport: a water box (same tracks) and the two halves of a half box."""
    # --- validation
    nv = 2 * n
    a_ = simulate(SimulationConfig(water_phantom(200.0), 200.0, "em", nv, 31))
    b_ = simulate_voxel(VoxelSimulationConfig(water_box(), 200.0, "em", nv, 31))
    valid = {"water_box": {"slab": stats(a_), "voxel": stats(b_),
                           "identical_tracks": bool(a_.n_tracks == b_.n_tracks and np.array_equal(a_.x_mm, b_.x_mm))}}
    hb = half_box(100.0, 1.0)
    for x_beam, mat in ((-15.0, "G4_WATER"), (15.0, BONE)):
        v = simulate_voxel(VoxelSimulationConfig(hb, 200.0, "em", nv, 41, beam="field", field_x_mm=(x_beam, x_beam)))
        s = simulate(SimulationConfig(Phantom((Slab(mat, 100.0),)), 200.0, "em", nv, 42))
        sv, ss = stats(v, x_beam), stats(s)
        valid[f"half_box_{mat}_x{x_beam:+.0f}mm"] = {
            "voxel": sv, "homogeneous_slab": ss,
            "energy_mean_diff_sigma": (sv["energy_mean_MeV"] - ss["energy_mean_MeV"])
            / math.hypot(sv["energy_mean_err_MeV"], ss["energy_mean_err_MeV"]),
            "energy_sd_diff_sigma": (sv["energy_sd_MeV"] - ss["energy_sd_MeV"])
            / math.hypot(sv["energy_sd_err_MeV"], ss["energy_sd_err_MeV"]),
            "theta_sd_diff_sigma": (sv["theta_sd_mrad"] - ss["theta_sd_mrad"])
            / math.hypot(sv["theta_sd_err_mrad"], ss["theta_sd_err_mrad"]),
            "x_sd_diff_sigma": (sv["x_sd_mm"] - ss["x_sd_mm"]) / math.hypot(sv["x_sd_err_mm"], ss["x_sd_err_mm"]),
        }
    return valid


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--protons", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="bench/results/voxel.json")
    ap.add_argument("--speed-only", action="store_true", help="only the speed part (keeps the rest of --out)")
    a = ap.parse_args()
    n = a.protons
    speed, ratio = _speed(n, a.repeats)
    if a.speed_only:
        old = json.loads(Path(a.out).read_text()) if Path(a.out).exists() else {}
        old.update({"protons": n, "repeats": a.repeats, "speed": speed, "ratio": ratio,
                    "speed_threads": os.environ.get("PPNN_THREADS"), "speed_load_average": list(os.getloadavg())})
        write_json_atomic(Path(a.out), old, allow_nan=False)
        for k, v in speed.items():
            print(f"{k:42s} {v['protons_per_s']:10.0f} p/s (fastest of {a.repeats})")
        print("ratios", {k: round(v, 3) for k, v in ratio.items()})
        return
    stepping = _stepping(n)
    valid = _validation(n)
    res = {"schema": "ppnn-bench-voxel/1", "protons": n, "repeats": a.repeats,
           "threads": os.environ.get("PPNN_THREADS") or os.environ.get("NUMBA_NUM_THREADS") or os.cpu_count(),
           "cpu_count": os.cpu_count(), "load_average": list(os.getloadavg()), "python": platform.python_version(),
           "speed": speed, "ratio": ratio, "stepping_at_interface": stepping, "validation": valid}
    write_json_atomic(Path(a.out), res, allow_nan=False)
    for k, v in speed.items():
        print(f"{k:42s} {v['protons_per_s']:10.0f} p/s  steps {v.get('mean_steps_per_proton', float('nan')):7.1f}")
    print("ratios", {k: round(v, 3) for k, v in ratio.items()})
    for part, d in stepping.items():
        for k, v in d.items():
            print(f"{part:22s} {k:32s} {v['seconds']:6.2f} s steps {v.get('mean_steps_per_proton', float('nan')):7.1f} "
                  f"E {v['energy_mean_MeV']:.4f} +- {v['energy_mean_err_MeV']:.4f} sd {v['energy_sd_MeV']:.4f} "
                  f"th {v['theta_sd_mrad']:.3f} x {v['x_sd_mm']:.3f} {v.get('identical_to_slab', '')}")
    for k, v in valid.items():
        print(k, {kk: (round(vv, 2) if isinstance(vv, float) else vv) for kk, vv in v.items() if not isinstance(vv, dict)})


if __name__ == "__main__":
    main()
