"""Interaction data + motion-prior training entry point.

    python train.py [--objects 22] [--batch 256] [--batches 4] [--out runs/datagen]

Today this runs the first stage on the embedded default: it generates the procedural training
objects (the paper's 11 training categories), converts them to MJCF, and streams batches of
action-motion pairs (point clouds with RGB + normals, actions, rigid motions, masks, end states)
from the batched MJX engine on the default JAX device (GPU if present, else CPU). It saves the
statistics, one batch and a figure under --out. The motion prior that consumes these batches is
not part of this release yet, so no model is trained.
"""

from __future__ import annotations

import argparse
import sys

from mjx_iad.datagen import DatagenConfig, run


def main(argv: list[str] | None = None) -> int:
    d = DatagenConfig()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=d.out, help=f"output folder (objects cache, stats, sample, figure); default {d.out}")
    ap.add_argument("--objects", type=int, default=d.objects,
                    help=f"procedural objects, cycled over the 11 training categories (default {d.objects})")
    ap.add_argument("--points", type=int, default=d.points, help=f"surface samples per object (default {d.points})")
    ap.add_argument("--cloud", type=int, default=d.cloud, help=f"points per observed cloud (default {d.cloud})")
    ap.add_argument("--batch", type=int, default=d.batch, help=f"interactions per device call (default {d.batch})")
    ap.add_argument("--batches", type=int, default=d.batches, help=f"device calls (default {d.batches})")
    ap.add_argument("--chunk", type=int, default=None, help="vmap at most this many envs at once (memory bound)")
    ap.add_argument("--seed", type=int, default=d.seed, help="seed for objects and sampling (default 0)")
    args = ap.parse_args(argv)
    if args.batch < 1 or args.batches < 1 or args.objects < 1:
        ap.error("--batch, --batches and --objects must be positive")
    run(DatagenConfig(out=args.out, objects=args.objects, points=args.points, cloud=args.cloud, batch=args.batch,
                      batches=args.batches, seed=args.seed, chunk=args.chunk))
    return 0


if __name__ == "__main__":
    sys.exit(main())
