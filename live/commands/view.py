"""`dany view`: see the couple dance, in a window, as a PNG, an MP4 or a GIF, or live over OSC."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from dany.engine.errors import UserError
from dany.live.addresses import parse_address
from dany.live.commands.common import check_out_file

WINDOW_SIZE = (1280, 720)
GIF_SIZE = (640, 360)


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the options of `dany view`."""
    parser.add_argument(
        "file", nargs="?", type=Path, help="a motion file: dany .npz (lead, optional partner), BVH or AIST-M"
    )
    parser.add_argument(
        "--aist-m",
        action="store_true",
        help="the file is a trusted AIST-M pickle (.pkl/.npy): read it (a pickle can run code)",
    )
    out = parser.add_mutually_exclusive_group()
    out.add_argument("--png", type=Path, metavar="OUT.png", help="write one frame to a PNG")
    out.add_argument("--video", type=Path, metavar="OUT.mp4", help="write the whole take to an MP4")
    out.add_argument("--gif", type=Path, metavar="OUT.gif", help="write the whole take to a GIF (<= 50 fps)")
    out.add_argument("--osc", metavar="HOST:PORT", help="live: listen for /lead/joints, /partner/joints")
    out.add_argument(
        "--sheet",
        type=Path,
        metavar="OUT.png",
        help="write a contact sheet: a row of frames of FILE (and one of each --compare file)",
    )
    parser.add_argument(
        "--compare",
        type=Path,
        action="append",
        default=[],
        metavar="FILE",
        help="with --sheet: another take of the same lead for a row below (repeatable)",
    )
    parser.add_argument(
        "--sheet-frames", type=int, default=6, metavar="N", help="with --sheet: frames per row (default 6)"
    )
    parser.add_argument(
        "--frame", type=int, default=0, metavar="N", help="the frame for --png, or where the window starts"
    )
    parser.add_argument("--size", metavar="WxH", help="pixels (default 1280x720; 640x360 for --gif)")
    parser.add_argument(
        "--ctl", metavar="HOST:PORT", help="with --osc: send [ and ] as /ctl/lambda to the engine here"
    )
    parser.add_argument(
        "--max-frames",
        type=int,
        metavar="N",
        help="close the window after drawing N frames; with --video or --gif, export the first N frames",
    )
    parser.add_argument("--stats", action="store_true", help="print the measured frame rate at the end")


def run(args: argparse.Namespace) -> int:
    """Run `dany view` with parsed args."""
    if args.osc is not None:
        if args.file is not None:
            raise UserError("give either a FILE or --osc, not both")
        return _view_osc(args)
    if args.file is None:
        raise UserError("give a motion FILE (.npz, .bvh) to view, or --osc HOST:PORT for a live stream")
    if args.max_frames is not None and args.max_frames < 1:
        raise UserError("--max-frames must be at least 1")
    if args.compare and args.sheet is None:
        raise UserError("--compare goes with --sheet")
    out = args.png or args.video or args.gif or args.sheet
    if out is not None:
        flag = "--png" if args.png else "--video" if args.video else "--gif" if args.gif else "--sheet"
        check_out_file(out, flag)
    clip = load_clip(args.file, allow_pickle=args.aist_m)
    if args.sheet is not None:
        return _sheet(args, clip)
    if not 0 <= args.frame < len(clip):
        raise UserError(f"--frame {args.frame} is outside the take (0..{len(clip) - 1})")
    if args.png is not None:
        from dany.viewer.offscreen import write_png

        write_png(args.png, clip, args.frame, _size(args.size, WINDOW_SIZE))
        print(f"wrote {args.png}")
        return 0
    if args.video is not None or args.gif is not None:
        size = _size(args.size, GIF_SIZE if args.gif else WINDOW_SIZE)
        if args.max_frames is not None:
            clip = _first_frames(clip, args.max_frames)
        return _export(args.video or args.gif, clip, size, args)
    from dany.viewer.window import FileSource

    return _window(FileSource(clip, start=args.frame), args, title=f"dany: {args.file.name}")


def _sheet(args, clip) -> int:
    """A contact sheet of FILE and every --compare file, frames evenly over the shortest take."""
    import numpy as np

    from dany.viewer.offscreen import contact_sheet

    if not 1 <= args.sheet_frames <= 24:
        raise UserError("--sheet-frames must lie in 1..24")
    rows = [(args.file.stem, clip)]
    for other in args.compare:
        rows.append((other.stem, load_clip(other, allow_pickle=args.aist_m)))
    n = min(len(c) for _, c in rows)
    start = min(args.frame, n - 1)
    frames = np.linspace(start, n - 1, args.sheet_frames + 2)[1:-1].round().astype(int).tolist()
    if args.sheet_frames == 1:
        frames = [start]
    size = contact_sheet(args.sheet, rows, frames, _size(args.size, (320, 360)))
    print(f"wrote {args.sheet} ({size[0]}x{size[1]}: {len(rows)} rows x {len(frames)} frames {frames})")
    return 0


def load_clip(path: Path, *, allow_pickle: bool = False):
    """A motion file (dany .npz, BVH, AIST-M) as a Clip at its own frame rate, read by the engine's reader."""
    from dany.engine.motion.files import load_take
    from dany.viewer.scene import Clip

    take = load_take(path, allow_pickle=allow_pickle)
    return Clip(lead=take.lead, partner=take.partner, aligned=take.aligned, fps=take.fps, troupe=take.troupe)


def _first_frames(clip, n: int):
    """The clip cut to its first n frames."""
    from dataclasses import replace

    def cut(a):
        return None if a is None else a[:n]

    return replace(
        clip,
        lead=clip.lead[:n],
        partner=cut(clip.partner),
        aligned=cut(clip.aligned),
        troupe=cut(clip.troupe),
    )


def _size(text: str | None, default: tuple[int, int]) -> tuple[int, int]:
    if text is None:
        return default
    w, sep, h = text.lower().partition("x")
    if not sep or not w.isdigit() or not h.isdigit() or not (16 <= int(w) <= 8192 and 16 <= int(h) <= 8192):
        raise UserError(f"--size {text}: expected WxH with 16..8192 pixels each, e.g. 1280x720")
    # video encoders want even sizes; rounding down by one pixel is invisible
    return int(w) // 2 * 2, int(h) // 2 * 2


def _export(path: Path, clip, size: tuple[int, int], args) -> int:
    import numpy as np

    from dany.viewer.offscreen import export

    if path.suffix.lower() not in (".mp4", ".gif", ".mov", ".mkv"):
        raise UserError(f"{path}: unknown video type (use .mp4 or .gif)")
    start = time.perf_counter()
    seconds = export(path, clip, size, progress=sys.stderr.isatty())
    total = time.perf_counter() - start
    print(f"wrote {path} ({len(seconds)} frames)")
    if args.stats and seconds:
        print(
            f"offscreen render: median {1 / float(np.median(seconds)):.1f} fps at {size[0]}x{size[1]}; "
            f"export with encoding: {len(seconds) / total:.1f} fps"
        )
    return 0


def _view_osc(args) -> int:
    from dany.viewer.osc_source import OscSource

    try:
        host, port = parse_address(args.osc, listen=True)
    except ValueError as exc:
        raise UserError(f"--osc {exc}") from exc
    try:
        ctl = parse_address(args.ctl) if args.ctl else None
    except ValueError as exc:
        raise UserError(f"--ctl {exc}") from exc
    on_lambda = None
    if ctl is not None:
        from pythonosc.udp_client import SimpleUDPClient

        client = SimpleUDPClient(*ctl)

        def on_lambda(lam: float) -> None:
            client.send_message("/ctl/lambda", float(lam))

    try:
        source = OscSource(host, port).start()
    except OSError as exc:
        raise UserError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from exc
    try:
        return _window(source, args, title=f"dany: live {host}:{source.port}", on_lambda=on_lambda)
    finally:
        source.stop()


def _window(source, args, *, title: str, on_lambda=None) -> int:
    from dany.viewer.window import WindowError, run_window

    try:
        stats = run_window(
            source,
            size=_size(args.size, WINDOW_SIZE),
            title=title,
            on_lambda=on_lambda,
            max_frames=args.max_frames,
        )
    except WindowError as exc:
        raise UserError(str(exc)) from exc
    if args.stats:
        print(f"window: median {stats.median_fps():.1f} fps over {len(stats.frame_s)} frames")
    return 0
