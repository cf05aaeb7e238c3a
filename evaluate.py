"""CPU evaluation entry point: execute actions on objects in C MuJoCo and score them.

    python evaluate.py [--procedural 10] [--objects DIR ...] [--actions 64] [--out runs/eval]

Today this evaluates the random-interaction policy (a random movable part, a visible point of it,
a direction uniform on the sphere; the paper's baseline B sampler) with the paper's action success
rate (ASR) per object and category. Objects: --objects takes converted MJCF folders, URDF files or
PartNet-Mobility folders (converted into --out/converted); --procedural N adds N procedural objects of
the paper's 10 test categories. Writes --out/evaluation.json and --out/asr.png.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from converters.errors import InputError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", nargs="*", default=[], help="MJCF folders (model.xml), URDF files or PartNet folders")
    ap.add_argument("--procedural", type=int, default=10,
                    help="add this many procedural objects of the 10 test categories (default 10; 0 for none)")
    ap.add_argument("--actions", type=int, default=64, help="random actions per object (default 64)")
    ap.add_argument("--seed", type=int, default=0, help="seed for objects and actions (default 0)")
    ap.add_argument("--out", default="runs/eval", help="output folder (default runs/eval)")
    args = ap.parse_args(argv)

    from converters.urdf2mjcf import convert
    from mjx_iad import evaluation
    from mjx_iad.datagen import procedural_objects
    from mjx_iad.objects.registry import TEST_CATEGORIES

    out = Path(args.out)
    folders = []
    try:
        for src in args.objects:
            src = Path(src)
            if (src / "model.xml").is_file():
                folders.append(str(src))
            else:
                dst = out / "converted" / (src.stem if src.is_file() else src.name)
                convert(src, dst)
                folders.append(str(dst))
    except InputError as e:
        print(f"evaluate: error: {e}", file=sys.stderr)
        return 2
    if args.procedural:
        folders += procedural_objects(out / "objects", args.procedural, TEST_CATEGORIES, args.seed + 1)
    if not folders:
        ap.error("no objects: give --objects or --procedural N")
    report = evaluation.random_policy(folders, evaluation.RandomPolicyConfig(actions=args.actions, seed=args.seed))
    evaluation.save(report, out)
    print(f"random policy: ASR {report['asr']:.3f} over {report['actions']} actions; wrote {out / 'evaluation.json'}, "
          f"{out / 'asr.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
