"""`dany data import`: convert a folder of takes into dany's .npz pair files."""

from __future__ import annotations

import argparse
from pathlib import Path

from dany.engine.errors import UserError
from dany.live.commands.common import check_out_dir, check_positive

CMU_ACK = (
    "The data used in this project was obtained from mocap.cs.cmu.edu. "
    "The database was created with funding from NSF EIA-0196217."
)


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    imp = sub.add_parser(
        "import",
        help="convert CMU-style BVH pairs or AIST-M files into one .npz per take",
        description="Convert a folder of takes into one .npz pair file per take (the motion file "
        "contract of docs/contracts.md). "
        "CMU-style pairs `60_k...bvh` (lead) with `61_k...bvh` (follow); a lone BVH becomes a solo "
        "file; AIST-M Lead-Partner files keep their music features.",
    )
    imp.add_argument("folder", type=Path, help="folder of BVH pairs or AIST-M files")
    imp.add_argument("--out", type=Path, required=True, help="output folder for the .npz files")
    imp.add_argument("--fps", type=float, default=30.0, help="frame rate to resample to (default 30)")
    imp.add_argument("--joint-map", type=Path, help="JSON map from SMPL-24 names to this skeleton's joints")
    imp.add_argument("--music-dir", type=Path, help="AIST-M music feature folder (<music id>.json)")
    imp.add_argument(
        "--aist-m",
        action="store_true",
        help="the folder's .pkl/.npy files are trusted AIST-M pickles: read them (a pickle can run code)",
    )


def run(args: argparse.Namespace) -> int:
    import sys
    import warnings

    from tqdm import tqdm

    from dany.engine.motion.files import find_takes, load_pair, save_take

    check_positive(args.fps, "--fps")
    check_out_dir(args.out)
    takes = find_takes(args.folder)
    if not takes:
        raise UserError(f"{args.folder}: no BVH, .npz or AIST-M files found")
    args.out.mkdir(exist_ok=True)
    any_cmu = False
    for name, lead_path, partner_path in tqdm(takes, desc="importing", unit="take"):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            take = load_pair(
                name,
                lead_path,
                partner_path,
                args.fps,
                joint_map=args.joint_map,
                music_dir=args.music_dir,
                allow_pickle=args.aist_m,
            )
        for warning in caught:
            tqdm.write(f"dany data: warning: {warning.message}", file=sys.stderr)
        save_take(args.out / f"{name}.npz", take)
        any_cmu |= lead_path.suffix.lower() == ".bvh"
        kind = "pair" if take.partner is not None else "solo"
        tqdm.write(f"{name}: {kind}, {len(take)} frames at {take.fps:g} fps ({take.duration:.1f} s)")
    if any_cmu and "cmu" in str(args.folder).lower():
        (args.out / "ACKNOWLEDGEMENT.txt").write_text(
            "CMU Graphics Lab Motion Capture Database, subjects 60 (lead) and 61 (follow), salsa.\n"
            + CMU_ACK
            + "\nTerms: free for research; may be included in products, not resold as data.\n"
        )
    print(f"wrote {len(takes)} takes to {args.out}")
    return 0
