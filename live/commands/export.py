"""`dany export`: a motion file as BVH for Blender and other tools, or played as a VMC performer.

`--bvh OUT.bvh` writes one dancer through `engine.motion.bvh.write_bvh` (SMPL-24 joint
names, centimetres, a T-pose rest facing +z in which every rotation is zero);
`--who both` writes the couple as two files in one world frame, `<stem>_lead.bvh` and
`<stem>_partner.bvh` (`write_bvh_pair`: Blender imports one skeleton per file).

`--vmc HOST:PORT` plays the file to a VMC receiver (an avatar app: VSeeFace's or Warudo's
VMC receiver, EVMC4U in Unity) as a performer would, one bundle per frame at the file's
frame rate, on the same fixed schedule `dany replay` keeps: the rotations are local
against a T-pose rest facing +z with identity rotations, as VRM-normalised avatars take
them (`live.vmc`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dany.engine.errors import UserError
from dany.live.addresses import parse_destinations
from dany.live.commands.common import check_out_file

WHO = ("partner", "lead", "both")


def configure(p: argparse.ArgumentParser) -> None:
    """Add the options of `dany export`."""
    p.add_argument("file", type=Path, help="motion file: a dany .npz (generated, recorded) or a BVH")
    p.add_argument(
        "--bvh",
        type=Path,
        metavar="OUT.bvh",
        help="write BVH (centimetres, SMPL-24 joint names); with --who both two files, "
        "<stem>_lead.bvh and <stem>_partner.bvh",
    )
    p.add_argument(
        "--vmc",
        metavar="HOST:PORT[,HOST:PORT]",
        help="play the file as a VMC performer to a VMC receiver (e.g. 127.0.0.1:39540), at its frame rate",
    )
    p.add_argument(
        "--who",
        choices=WHO,
        help="which dancer: partner, lead or both (--bvh only); default: the partner where the file has one",
    )
    p.add_argument("--loop", action="store_true", help="with --vmc: start over at the end, until Ctrl-C")
    p.add_argument("--speed", type=float, default=1.0, help="with --vmc: playback speed (default 1.0)")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def _check(args: argparse.Namespace) -> list[tuple[str, int]] | None:
    if (args.bvh is None) == (args.vmc is None):
        raise UserError("give one of --bvh OUT.bvh or --vmc HOST:PORT")
    if args.bvh is not None:
        if args.bvh.suffix.lower() != ".bvh":
            raise UserError(f"--bvh {args.bvh}: the output must be a .bvh file")
        check_out_file(args.bvh, "--bvh")
        if args.loop or args.speed != 1.0:
            raise UserError("--loop and --speed are for --vmc")
        return None
    if args.who == "both":
        raise UserError("--vmc sends one performer: --who lead or --who partner (both needs --bvh)")
    if not 0 < args.speed <= 100:
        raise UserError(f"--speed must be above 0 and at most 100, got {args.speed:g}")
    try:
        return parse_destinations(args.vmc)
    except ValueError as exc:
        raise UserError(f"--vmc {exc}") from exc


def _dancers(args: argparse.Namespace):
    """(take, [(who, joints)]) for the dancers asked for."""
    from dany.engine.motion.files import load_take

    take = load_take(args.file, fps=None)
    who = args.who or ("partner" if take.partner is not None else "lead")
    if who in ("partner", "both") and take.partner is None:
        raise UserError(f"{args.file}: no partner in this file (a solo recording or a lead): use --who lead")
    chosen = ("lead", "partner") if who == "both" else (who,)
    return take, [(w, take.lead if w == "lead" else take.partner) for w in chosen]


def _write_bvh(args: argparse.Namespace, take, dancers) -> list[Path]:
    from dany.engine.motion.bvh import write_bvh, write_bvh_pair

    try:
        if len(dancers) == 2:
            return list(write_bvh_pair(args.bvh, take.lead, take.partner, take.fps))
        return [write_bvh(args.bvh, dancers[0][1], take.fps)]
    except ValueError as exc:  # NaN frames, a take without frames
        raise UserError(f"{args.file}: cannot write BVH: {exc}") from exc
    except OSError as exc:
        raise UserError(f"--bvh {args.bvh}: cannot write ({exc.strerror or exc})") from exc


def vmc_frames(joints):
    """Every frame of joints (T, 24, 3) as VMC bones: (names, positions (T, B, 3), quaternions (T, B, 4))."""
    import numpy as np

    from dany.engine.motion.rotations import rest_skeleton
    from dany.live.vmc import VmcPose

    joints = np.asarray(joints, dtype=np.float64)
    if not np.isfinite(joints).all():
        raise UserError("the file holds NaN or Inf joints: it cannot be played as VMC")
    return VmcPose(rest_skeleton(joints))(joints)


def _play_vmc(args: argparse.Namespace, destinations, take, joints) -> int:
    import socket

    import numpy as np

    from dany.live.commands.replay import _frame_budget, _send
    from dany.live.vmc import encode_frame

    names, positions, quaternions = vmc_frames(joints)
    try:
        targets = [socket.getaddrinfo(h, p, type=socket.SOCK_DGRAM)[0] for h, p in destinations]
    except socket.gaierror as exc:
        raise UserError(f"--vmc {args.vmc}: cannot resolve host ({exc.strerror})") from exc
    period = 1.0 / (float(take.fps) * args.speed)
    budget_args = argparse.Namespace(loop=args.loop, count=None, duration=None)
    n_total = _frame_budget(budget_args, len(joints), period)
    where = ", ".join(f"{h}:{p}" for h, p in destinations)
    if not args.quiet:
        print(
            f"export: {take.name}, {len(joints)} frames at {take.fps:g} fps as VMC -> {where}",
            file=sys.stderr,
        )

    def encode(sent: int, slot: float, k) -> bytes:
        return encode_frame(names, positions[k], quaternions[k], slot)

    progress = not args.quiet and sys.stderr.isatty()
    sent, errors, took = _send(np.arange(len(joints)), period, n_total, targets, progress, encode=encode)
    if not args.quiet:
        tail = f", {errors} send errors" if errors else ""
        end_line = "\r" if progress else ""
        print(f"{end_line}export: sent {sent} VMC frames ({took:.1f} s) to {where}{tail}", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    """Write the BVH file(s), or play the file as VMC until it ends or Ctrl-C; 0 on success."""
    destinations = _check(args)
    take, dancers = _dancers(args)
    if destinations is not None:
        return _play_vmc(args, destinations, take, dancers[0][1])
    paths = _write_bvh(args, take, dancers)
    if not args.quiet:
        what = " and ".join(w for w, _ in dancers)
        print(
            f"export: {what} of {take.name} ({len(take)} frames at {take.fps:g} fps) -> {', '.join(map(str, paths))}",
            file=sys.stderr,
        )
    return 0
