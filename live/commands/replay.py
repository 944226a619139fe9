"""`dany replay`: send a recorded lead over OSC at its real pace, as a mocap rig would.

Each frame goes out as `/lead/joints` (int frame, double time, 72 floats) at its slot
on a fixed schedule from the replay's start, so a slow moment catches up instead of
drifting. The time stamped is the slot itself, seconds since the replay start on this
machine's clock, as a rig stamps capture time: with `--speed 2` the lead simply dances
twice as fast. The frame counter and the time keep increasing across `--loop`s.

With `--view` the lead being sent is drawn in a window: the window owns the main
thread and the sending loop runs beside it; closing the window ends the replay like
Ctrl-C, and the end of the replay closes the window.
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from dany.engine.errors import UserError
from dany.live.addresses import DEFAULT_PORT, LEAD_ADDRESS, parse_destinations
from dany.live.commands.common import warn

PLAYBACK_RATE = 48000  # Hz: the music is decoded at a rate every sound card plays


def configure(p: argparse.ArgumentParser) -> None:
    """Add replay's arguments to its subparser."""
    p.add_argument("file", type=Path, help="motion file with a lead: BVH, dany .npz or AIST-M")
    p.add_argument(
        "--aist-m",
        action="store_true",
        help="the file is a trusted AIST-M pickle (.pkl/.npy): read it (a pickle can run code; never for a .npz)",
    )
    p.add_argument("--music", type=Path, help="also play this audio file through the speakers")
    p.add_argument(
        "--osc-out",
        default=f"127.0.0.1:{DEFAULT_PORT}",
        metavar="HOST:PORT[,HOST:PORT]",
        help=f"where to send /lead/joints (default 127.0.0.1:{DEFAULT_PORT}, what `dany live` listens on)",
    )
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1.0)")
    p.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    p.add_argument(
        "--rate", type=float, metavar="HZ", help="sending rate, e.g. 60 or 120 (default: the file's)"
    )
    p.add_argument(
        "--start-frame", type=int, default=0, metavar="N", help="first frame to send, in the file's frames"
    )
    p.add_argument("--count", type=int, metavar="N", help="stop after sending N frames")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds of replay")
    p.add_argument("--view", action="store_true", help="also show the lead being sent in a window")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def _check(args: argparse.Namespace) -> list[tuple[str, int]]:
    if not 0 < args.speed <= 100:
        raise UserError(f"--speed must be above 0 and at most 100, got {args.speed:g}")
    if args.rate is not None and not 1 <= args.rate <= 1000:
        raise UserError(f"--rate must be between 1 and 1000 Hz, got {args.rate:g}")
    if args.count is not None and args.count < 1:
        raise UserError(f"--count must be at least 1, got {args.count}")
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise UserError(f"--duration must be a positive number of seconds, got {args.duration:g}")
    if args.start_frame < 0:
        raise UserError(f"--start-frame must not be negative, got {args.start_frame}")
    try:
        return parse_destinations(args.osc_out)
    except ValueError as exc:
        raise UserError(f"--osc-out {exc}") from exc


def _load_lead(args: argparse.Namespace) -> tuple:
    """(lead (T, 24, 3), fps, name) as it will be sent."""
    from dany.engine.motion.files import load_take, resample, stature_notice

    take = load_take(args.file, fps=None, allow_pickle=args.aist_m)
    if (notice := stature_notice(take.lead)) is not None:
        warn("replay", f"{args.file}: {notice}")
    if args.start_frame >= len(take):
        raise UserError(f"--start-frame {args.start_frame}: {args.file} has {len(take)} frames")
    lead, fps = take.lead[args.start_frame :], float(take.fps)
    if args.rate is not None and abs(args.rate - fps) > 1e-9:
        lead, fps = resample(lead, fps, args.rate), float(args.rate)
    return lead, fps, take.name


def _open_music(args: argparse.Namespace):
    """The decoded music file, not yet playing (a bad file is the user's error)."""
    from dany.live.audio import FileAudioSource

    return FileAudioSource(args.music, PLAYBACK_RATE, play=True, loop=args.loop, capacity_s=1.0)


def _start_music(music) -> bool:
    """Start playing; False (after one line on why) when there are no speakers."""
    music.start()
    if not music.playing:
        music.close()
        print(f"replay: {music.note}; sending the lead without music", file=sys.stderr)
    return music.playing


def _frame_budget(args: argparse.Namespace, n_frames: int, period: float) -> int | None:
    """How many frames to send: the file once, or --count / --duration, or forever with --loop."""
    n_total = None if args.loop else n_frames
    if args.count is not None:
        n_total = args.count if n_total is None else min(n_total, args.count)
    if args.duration is not None:
        by_time = math.ceil(args.duration / period - 1e-9)
        n_total = by_time if n_total is None else min(n_total, by_time)
    return n_total


def _send(
    lead,
    period: float,
    n_total: int | None,
    targets: list,
    progress: bool,
    *,
    stop: threading.Event | None = None,
    on_frame: Callable[[int, float, object], None] | None = None,
    encode: Callable[[int, float, object], bytes] | None = None,
) -> tuple:
    """Send frames on schedule until n_total, Ctrl-C or `stop`; (frames sent, send errors, seconds).

    on_frame(frame, time, joints) sees every frame as it goes out (the viewer's feed);
    encode(frame, time, item) makes each datagram (default: `/lead/joints` of the joints;
    `dany export --vmc` sends VMC bundles on the same schedule).
    """
    from dany.live.osc_out import encode_joints

    if encode is None:

        def encode(frame: int, t: float, joints) -> bytes:
            return encode_joints(LEAD_ADDRESS, frame, t, joints)

    socks = {info[0]: socket.socket(info[0], socket.SOCK_DGRAM) for info in targets}
    sent, errors = 0, 0
    start = time.monotonic()
    try:
        while n_total is None or sent < n_total:
            slot = sent * period
            delay = start + slot - time.monotonic()
            if stop is not None:
                if stop.wait(max(delay, 0.0)):
                    break
            elif delay > 0:
                time.sleep(delay)
            joints = lead[sent % len(lead)]
            dgram = encode(sent, slot, joints)
            for family, _, _, _, sockaddr in targets:
                try:
                    socks[family].sendto(dgram, sockaddr)
                except OSError:  # nobody listening yet, or a full buffer: a rig keeps sending
                    errors += 1
            if on_frame is not None:
                on_frame(sent, slot, joints)
            sent += 1
            if progress and sent % max(1, round(1 / period)) == 0:
                print(f"\rreplay: {sent} frames, {slot:.1f} s", end="", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        for s in socks.values():
            s.close()
    return sent, errors, time.monotonic() - start


def _send_in_view(name, lead, period, n_total, targets, progress, music) -> tuple:
    """`_send` on a thread beside the viewer window, which draws each frame as it goes out."""
    try:
        from dany.viewer.window import LiveSource, WindowError, run_beside_window
    except ImportError as exc:  # the viewer's GL packages are not installed
        raise UserError(f"--view needs the viewer packages (glfw, moderngl): {exc}") from exc

    source = LiveSource()
    source.update(num_frames=n_total, note="replay")

    def show(frame: int, t: float, joints) -> None:
        source.update(lead=joints, frame=frame, time=t)

    def work(stop: threading.Event) -> tuple:
        # the music starts with the lead, once the window is up
        if music is not None:
            _start_music(music)
        return _send(lead, period, n_total, targets, progress, stop=stop, on_frame=show)

    try:
        result = run_beside_window(work, source, title=f"dany: replay {name}")
    except (WindowError, ImportError) as exc:
        raise UserError(str(exc)) from exc
    return result if result is not None else (0, 0, 0.0)


def run(args: argparse.Namespace) -> int:
    """Send the lead until the file (or --count/--duration) ends or Ctrl-C; 0 on success."""
    destinations = _check(args)
    lead, fps, name = _load_lead(args)
    music = _open_music(args) if args.music is not None else None
    try:
        targets = [socket.getaddrinfo(h, p, type=socket.SOCK_DGRAM)[0] for h, p in destinations]
    except socket.gaierror as exc:
        raise UserError(f"--osc-out {args.osc_out}: cannot resolve host ({exc.strerror})") from exc
    period = 1.0 / (fps * args.speed)  # seconds between frames on this machine's clock
    where = ", ".join(f"{h}:{p}" for h, p in destinations)
    if not args.quiet:
        head = f"{name}, {len(lead)} frames at {fps:g} fps x{args.speed:g}"
        print(f"replay: {head} -> {where}", file=sys.stderr)
    if music is not None and args.speed != 1.0:
        print("replay: music plays at normal speed; --speed changes only the lead", file=sys.stderr)
    progress = not args.quiet and sys.stderr.isatty()
    n_total = _frame_budget(args, len(lead), period)
    try:
        if args.view:
            sent, errors, took = _send_in_view(name, lead, period, n_total, targets, progress, music)
        else:
            if music is not None and not _start_music(music):
                music = None
            sent, errors, took = _send(lead, period, n_total, targets, progress)
    finally:
        if music is not None:
            music.close()
    if not args.quiet:
        tail = f", {errors} send errors" if errors else ""
        end_line = "\r" if progress else ""  # overwrite the progress line
        print(f"{end_line}replay: sent {sent} frames ({took:.1f} s) to {where}{tail}", file=sys.stderr)
    return 0
