"""RTK's reconstructions of a proton CT volume's projection stack (parallel or cone beam): the geometry, FDK and SART.

The conventions are those of :mod:`ppnn.imaging.volume` (its docstring: geometry, cone beam): RTK
rotates about its y axis through its origin; a parallel projection has source-to-detector distance 0,
a cone its source at the source distance D and the detector at ``CONE_DETECTOR_MAGNIFICATION`` D
(gantry angle = our rotation + 180 degrees, the columns reversed).  The stack and the volume are padded
by repeated edge rows (:func:`cone_pad_rows`) and cropped back.
"""

from __future__ import annotations

import math

import numpy as np

from ppnn.core.errors import PhysicsConfigError

__all__ = ["SART_LAMBDA", "CONE_DETECTOR_MAGNIFICATION", "RTK_WINDOWS", "rtk_geometry", "cone_pad_rows", "rtk_image",
           "rtk_reconstructions"]

#: relaxation of RTK's SART
SART_LAMBDA = 0.3
#: source-to-isocentre distance handed to RTK for a parallel beam (the rays' start, mm; any value
#: outside the object serves: with a source-to-detector distance of 0 the rays are parallel)
_PARALLEL_SID_MM = 10_000.0
#: a cone's detector handed to RTK: source-to-detector distance / source-to-isocentre distance (RTK's
#: Joseph forward projector integrates from the source to the detector only: a detector at the axis
#: would see half the object; ours, at the axis, is this plane's image scaled down by it)
CONE_DETECTOR_MAGNIFICATION = 2.0
#: RTK's ramp windows for our filter names (each at cut frequency 1)
RTK_WINDOWS = {"ramp": None, "shepp-logan": "SetSheppLoganCutFrequency", "cosine": "SetCosineCutFrequency",
               "hann": "SetHannCutFrequency"}


def rtk_geometry(angles_rad: np.ndarray, source_distance_mm: float | None = None):
    """RTK's geometry: one projection per angle (degrees).

    None: a parallel beam, gantry angle = our rotation.  ``source_distance_mm`` D: a cone beam
    with source-to-isocentre distance D, source-to-detector distance ``CONE_DETECTOR_MAGNIFICATION``
    D (the detector beyond the object; its pixels are ours at the axis magnified) and gantry angle
    = our rotation + 180 degrees (RTK's source is on its rotated +z side, ours upstream on -z; the
    detector's u axis is then our -u: the projections' columns are reversed, :func:`rtk_reconstructions`).
    """
    from itk import RTK as rtk

    g = rtk.ThreeDCircularProjectionGeometry.New()
    for a in np.asarray(angles_rad, dtype=np.float64):
        if source_distance_mm is None:
            g.AddProjection(_PARALLEL_SID_MM, 0.0, math.degrees(float(a)))
        else:
            d = float(source_distance_mm)
            g.AddProjection(d, CONE_DETECTOR_MAGNIFICATION * d, math.degrees(float(a)) + 180.0)
    return g


def cone_pad_rows(n_u: int, n_v: int, pixel_mm: float, v0_mm: float, source_distance_mm: float | None) -> int:
    """Detector rows added on each side of a stack (its edge rows repeated) so that every voxel of the
    (n_u, n_v, n_u) volume projects inside the padded detector: 1 for a parallel beam (RTK leaves the
    voxels on the outer row centres at 0); a cone magnifies a voxel at depth ``s`` towards the source
    by ``D / (D - s)``, ``s`` up to the square's half-diagonal (mm)."""
    if source_distance_mm is None:
        return 1
    d = float(source_distance_mm)
    s_max = math.sqrt(2.0) * n_u / 2 * pixel_mm
    y_max = max(abs(v0_mm), abs(v0_mm + n_v * pixel_mm))
    return 1 + int(math.ceil(y_max * (d / (d - s_max) - 1.0) / pixel_mm))


def rtk_image(array: np.ndarray, spacing_xyz: tuple[float, float, float], origin_xyz: tuple[float, float, float]):
    """An ``itk.Image[itk.F, 3]`` of ``array`` (indexed (z, y, x)), spacing and origin (x, y, z), mm."""
    import itk

    img = itk.GetImageFromArray(np.ascontiguousarray(array, dtype=np.float32))
    img.SetSpacing([float(s) for s in spacing_xyz])
    img.SetOrigin([float(o) for o in origin_xyz])
    return img


def rtk_reconstructions(projections_mm: np.ndarray, angles_rad: np.ndarray, pixel_mm: float, v0_mm: float,
                        filter_name: str, sart_iterations: int, sart_lambda: float = SART_LAMBDA, *,
                        source_distance_mm: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """RTK's FDK and SART of a stack ``projections_mm`` (n_angles, n_v, n_u), mm.

    The detector columns are centred on the axis (u = 0 at column (n_u - 1)/2), row 0 at
    ``v0_mm`` (our beam-frame u, v; a cone's detector at the axis, :func:`rtk_geometry`);
    ``source_distance_mm``: None parallel, else a cone from that distance.  The volume is
    (n_u, n_v, n_u) voxels of ``pixel_mm`` centred on the axis (RTK's frame); returns
    (fdk, sart), each (nz, ny, nx) of the line integrals' function.
    """
    import itk
    from itk import RTK as rtk

    if filter_name not in RTK_WINDOWS:
        raise PhysicsConfigError(f"filter_name must be one of {', '.join(RTK_WINDOWS)}, got {filter_name!r}")
    n_a, n_v, n_u = projections_mm.shape
    c0 = -(n_u - 1) / 2 * pixel_mm
    i3 = itk.Image[itk.F, 3]
    geometry = rtk_geometry(angles_rad, source_distance_mm)
    # p rows more on each side of the projections and the volume (the edge rows repeated), cropped
    # after: RTK's back-projection leaves the voxels whose centre projects onto the detector's outer
    # row centres at 0; in a parallel beam the rows are independent, so one padded row changes no
    # other row; a cone's outer voxels project further out (cone_pad_rows), and SART fits the
    # padded rows with the padded volume's
    p = cone_pad_rows(n_u, n_v, pixel_mm, v0_mm, source_distance_mm)
    st = projections_mm if source_distance_mm is None else projections_mm[:, :, ::-1]  # a cone's RTK u = our -u
    padded = np.concatenate([np.repeat(st[:, :1], p, axis=1), st, np.repeat(st[:, -1:], p, axis=1)], axis=1)
    v_pad = v0_mm - p * pixel_mm
    m = 1.0 if source_distance_mm is None else CONE_DETECTOR_MAGNIFICATION
    proj = rtk_image(padded, (m * pixel_mm, m * pixel_mm, 1.0), (m * c0, m * v_pad, 0.0))

    def blank():
        return rtk_image(np.zeros((n_u, n_v + 2 * p, n_u)), (pixel_mm,) * 3, (c0, v_pad, c0))

    fdk = rtk.FDKConeBeamReconstructionFilter[i3].New()
    fdk.SetInput(0, blank())
    fdk.SetInput(1, proj)
    fdk.SetGeometry(geometry)
    ramp = fdk.GetRampFilter()
    ramp.SetTruncationCorrection(0.0)
    if RTK_WINDOWS[filter_name] is not None:
        getattr(ramp, RTK_WINDOWS[filter_name])(1.0)
    fdk.Update()
    sart = rtk.SARTConeBeamReconstructionFilter[i3, i3].New()
    sart.SetInput(0, blank())
    sart.SetInput(1, proj)
    sart.SetGeometry(geometry)
    # the projectors are named: RTK's default choice fails on a parallel geometry
    sart.SetForwardProjectionFilter(sart.ForwardProjectionType_FP_JOSEPH)
    sart.SetBackProjectionFilter(sart.BackProjectionType_BP_JOSEPH)
    sart.SetNumberOfIterations(int(sart_iterations))
    sart.SetLambda(float(sart_lambda))
    sart.Update()
    return (np.array(itk.GetArrayFromImage(fdk.GetOutput())[:, p:-p], dtype=np.float64),
            np.array(itk.GetArrayFromImage(sart.GetOutput())[:, p:-p], dtype=np.float64))
