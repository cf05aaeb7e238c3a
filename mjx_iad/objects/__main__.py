"""Procedural PartNet-Mobility-style objects.

python -m mjx_iad.objects CATEGORY --seed S -o DIR      write one object folder
python -m mjx_iad.objects --list                        list categories (train / test split)
python -m mjx_iad.objects --contact-sheet out.png       render one object of every category
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mjx_iad.objects.registry import GENERATORS, TEST_CATEGORIES, TRAIN_CATEGORIES, generate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m mjx_iad.objects",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("category", nargs="?", help="category to generate (see --list)")
    parser.add_argument("--seed", type=int, default=0, help="seed: the same seed gives byte-identical files")
    parser.add_argument("-o", "--out", help="output folder for CATEGORY (PartNet-Mobility layout)")
    parser.add_argument("--list", action="store_true", help="list the categories and their split")
    parser.add_argument(
        "--contact-sheet",
        metavar="PNG",
        help="render one object of every category (with --seed) into PNG using MuJoCo's renderer",
    )
    parser.add_argument(
        "--tile", type=int, default=256, help="contact-sheet tile size in pixels (default 256)"
    )
    args = parser.parse_args(argv)

    if args.list:
        for split, cats in (("train", TRAIN_CATEGORIES), ("test", TEST_CATEGORIES)):
            for c in cats:
                status = "" if c in GENERATORS else "  (no generator yet)"
                print(f"{split:5s}  {c}{status}")
        return 0
    if args.contact_sheet:
        from mjx_iad.objects.contact_sheet import contact_sheet

        path = contact_sheet(Path(args.contact_sheet), seed=args.seed, tile=args.tile)
        print(f"wrote {path}")
        return 0
    if not args.category or not args.out:
        parser.error("give CATEGORY and -o DIR (or --list / --contact-sheet)")
    try:
        builder = generate(args.category, args.seed)
    except KeyError as e:
        print(f"objects: error: {e.args[0]}", file=sys.stderr)
        return 2
    out = builder.write(args.out)
    movable = sum(j.type != "fixed" for j in builder.joints)
    print(f"wrote {out} ({args.category}, seed {args.seed}, {movable} movable parts)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
