"""``arcal demo``: the main job on built-in defaults.

Until the calibration station and the scorer land, it shows what the model eye predicts: the
paper's headline numbers through ``arcal predict``.
"""

from __future__ import annotations

import shlex

__all__ = ["register"]

EXAMPLES = [
    "predict eyes --ipd 64mm --fixation=0,0,-0.3m",
    "predict disparity --fixation=0,0,-0.5m --display-distance 0.7m --render static",
    "predict disparity --fixation=0,0,-1m --display-distance inf --render rotation-center",
    "predict threshold --display-distance 0.7m --render static",
    "predict threshold --display-distance inf --render rotation-center",
]


def register(sub):
    p = sub.add_parser("demo", help="run the main job on built-in defaults")
    p.add_argument("--out", default=None, help="folder for figures (optional)")
    p.add_argument("--force", action="store_true")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args) -> int:
    from arcal.cli.main import main

    examples = list(EXAMPLES)
    if args.out:
        import os

        os.makedirs(args.out, exist_ok=True)
        force = " --force" if args.force else ""
        examples += [
            f"predict map --display-distance inf --render rotation-center --out {os.path.join(args.out, 'map.png')}{force}",
            f"predict horopter --out {os.path.join(args.out, 'horopter.png')}{force}",
        ]
    for ex in examples:
        print(f"$ arcal {ex}")
        rc = main(shlex.split(ex))
        print()
        if rc:
            return rc
    return 0
