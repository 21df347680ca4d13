"""``python -m ppnn ct``: a proton CT slice of a voxel phantom reconstructed along one estimator's paths."""

from __future__ import annotations

import argparse

from ppnn.cli.imaging_options import add_beam_arguments, add_output_arguments, check_output_arguments

__all__ = ["HELP", "add_arguments", "run"]

HELP = "simulate a 360-degree proton CT scan and reconstruct a slice along an estimator's paths (HDF5 rsp, rsp_true)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--phantom", default="ctp404", help="shipped voxel phantom or a TOML/JSON file (default ctp404)")
    parser.add_argument("--method", default="mlp", help="true | slp | csp | mlp | ppnn | ... (default mlp)")
    parser.add_argument("--protons", type=int, default=1_000_000, help="primaries over all angles (default 1000000)")
    parser.add_argument("--angles", type=int, default=180, help="projections over 360 degrees (default 180)")
    add_beam_arguments(parser)
    parser.add_argument("--pixel-mm", type=float, default=1.0, help="detector bin and pixel, mm (default 1)")
    parser.add_argument("--field-half-mm", type=float, default=80.0, help="half width of the field, mm (default 80)")
    parser.add_argument("--filter", default="shepp-logan", help="ramp | shepp-logan | cosine | hann (default shepp-logan)")
    parser.add_argument("--sart-iterations", type=int, default=8, help="SART passes (default 8)")
    add_output_arguments(parser, cut_help="cut width", out_metavar="CT.h5", mha_image="rsp")


def run(args: argparse.Namespace) -> int:
    """Scan and reconstruct; print the RSP error over the inserts and the time; returns 0."""
    # numba, scikit-image and torch load here, not at import: `ppnn --help` stays fast
    from ppnn.imaging.ct import CTConfig, make_ct, write_ct
    from ppnn.imaging.fom import insert_rsp_table, mean_abs_rsp_error_percent, write_mha

    check_output_arguments(args)
    cfg = CTConfig(args.phantom, args.method, args.protons, args.angles, args.seed, args.energy_MeV, args.physics,
                   args.pixel_mm, args.field_half_mm, n_sigma=args.cut_sigma, filter_name=args.filter,
                   sart_iterations=args.sart_iterations, model=args.model)
    ct = make_ct(cfg, progress=not args.no_progress)
    write_ct(args.out, ct)
    if args.mha:
        write_mha(args.mha, ct.rsp, (ct.pixel_mm, ct.pixel_mm),
                  (float(ct.z_centres_mm[0]), float(ct.x_centres_mm[0])))
    table = insert_rsp_table(ct.rsp, ct.rsp_true, ct.x_centres_mm, ct.z_centres_mm, cfg.phantom)
    err = f", mean |RSP error| over {len(table)} inserts {mean_abs_rsp_error_percent(table):.2f} %" if table else ""
    print(f"{args.out}: {args.method} CT of {cfg.phantom.name}, {cfg.n_angles} angles, {ct.rsp.shape[1]} x "
          f"{ct.rsp.shape[0]} pixels of {ct.pixel_mm:g} mm, {ct.meta['protons_kept']} of {cfg.n_protons} protons "
          f"kept{err}, {ct.meta['wall_time_s']:.1f} s")
    return 0
