"""``streetnavd world``: generate the synthetic city and write it (and a scenario) for people and tools.

Besides the preview, street metadata and the scenario's mission, it writes the city's orthophoto in
the forms ``landmark make`` reads (docs/planning.md): ``orthophoto.png`` with ``orthophoto.json``
(its GSD, the pixel of NED (0, 0) and the WGS84 origin) and, when rasterio is installed (the
``geo`` extra), ``orthophoto.tif``, a GeoTIFF in a transverse Mercator projection centred on the
origin (its grid is the NED grid: no resampling on the way back).
"""

from __future__ import annotations

import argparse
import json

from streetnavd.commands.common import output_dir, positive_float, seed

NAME = "world"
HELP = "write the synthetic city: orthophoto, height map, street metadata, preview, scenario mission"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=seed, default=0)
    parser.add_argument("--out", type=output_dir, required=True, metavar="DIR")
    parser.add_argument("--scenario", default="paper", help="also write this scenario's mission and templates")
    parser.add_argument("--full-ortho", action="store_true",
                        help="also write the full-resolution orthophoto (0.1 m/px, large) and height map")
    parser.add_argument("--ortho-gsd-m-px", type=positive_float, default=0.2,
                        help="GSD of orthophoto.png/.tif for landmark make (default 0.2, a multiple of 0.1)")
    parser.add_argument("--no-ortho", action="store_true", help="do not write orthophoto.png/.json/.tif")
    parser.add_argument("--no-scenario", action="store_true",
                        help="skip the scenario's mission and templates (choosing its path takes ~10 s)")
    from streetnavd.sim.map_gap import DEFAULT_MAP_GAP, GAPS

    parser.add_argument("--map-gap", choices=GAPS, default=DEFAULT_MAP_GAP,
                        help="the orthophoto for landmark make and the scenario's templates are another capture "
                             f"of the city than the flight day's (sim --map-gap; default {DEFAULT_MAP_GAP}); "
                             "none: the flight day's own image")


def run(args: argparse.Namespace) -> int:
    import cv2

    from streetnavd.sim.city import WorldConfig, load_or_generate
    from streetnavd.sim.map_gap import MapCapture
    from streetnavd.sim.preview import world_preview
    from streetnavd.sim.scenarios import PAPER_ORIGIN, build_scenario

    args.out.mkdir(parents=True, exist_ok=True)
    scenario = None if args.no_scenario else build_scenario(args.scenario, args.seed, out_dir=args.out / "scenario",
                                                            map_gap=args.map_gap)
    world = load_or_generate(WorldConfig(seed=args.seed)) if scenario is None else scenario.world
    if scenario is not None:
        map_world = scenario.map
    else:
        capture = MapCapture.for_gap(args.map_gap, args.seed)
        map_world = world if capture is None else load_or_generate(world.config, capture=capture)
    origin = PAPER_ORIGIN if scenario is None else scenario.mission.origin
    cv2.imwrite(str(args.out / "preview.png"), world_preview(world, None if scenario is None else scenario.mission))
    (args.out / "streets.json").write_text(json.dumps(world.metadata(), indent=1) + "\n")
    if args.full_ortho:
        cv2.imwrite(str(args.out / "ortho.png"), world.ortho_bgr)
        cv2.imwrite(str(args.out / "height_dm.png"), world.height_dm)
    print(f"world seed {args.seed} ({world.generation_s:.1f} s): {len(world.streets)} streets, "
          f"{len(world.intersections)} intersections, {len(world.buildings)} buildings; "
          f"{world.raster.width_px}x{world.raster.height_px} px at {world.raster.gsd_m_px} m/px")
    print(f"wrote {args.out}/preview.png, streets.json" + ("" if scenario is None else ", scenario/mission.yaml"))
    if not args.no_ortho:
        from streetnavd.errors import InputError
        from streetnavd.planning.ortho_export import write_world_orthophoto

        try:
            # The map survey (--map-gap), not the flight day the simulated camera sees.
            written = write_world_orthophoto(map_world, origin, args.out, args.ortho_gsd_m_px)
        except ValueError as exc:
            raise InputError(f"--ortho-gsd-m-px: {exc}") from None
        print("wrote " + ", ".join(str(p) for p in written.files) + f" (the map survey, map gap {args.map_gap})")
        if not any(p.suffix == ".tif" for p in written.files):
            print("no orthophoto.tif: writing GeoTIFFs needs rasterio (pip install 'streetnavd[geo]'); "
                  "landmark make reads the PNG with its .json sidecar instead")
        print("landmark make: streetnavd landmark make " + " ".join(written.landmark_make_args)
              + " --mission-in MISSION.yaml --out DIR")
    return 0
