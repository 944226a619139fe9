"""`dany live`: the lead over OSC, music from the sound card (or a file), the partner out over OSC.

Threads: OSC receive, audio callback, engine (`live.session.LiveSession`), paced sender,
background recorder flushes; the main thread prints a status line per second or, with
`--view`, runs the window. Ctrl-C, SIGTERM, `--duration` and closing the window all end
the session the same way: the unit in progress is finished, the queued partner frames
are sent, and the recording is flushed.

Settings may come from a TOML file (`--config`): its keys are the long option names with
underscores (`osc_in = "0.0.0.0:9010"`, `lambda = 0.7`, `no_guidance = true`); flags given
on the command line override it.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dany.engine.errors import UserError
from dany.live.addresses import (
    BEAT_ADDRESS,
    DEFAULT_HOST,
    DEFAULT_OUT_PORT,
    DEFAULT_PORT,
    DEFAULT_VMC_OUT_PORT,
    DEFAULT_VMC_PORT,
    parse_address,
    parse_destinations,
)
from dany.live.commands.common import check_out_file, check_seed
from dany.live.commands.generate import (
    add_forecast_option,
    add_model_options,
    add_troupe_option,
    controls_from,
    lambdas_from,
    load_model,
)
from dany.live.toml_file import read_toml

if TYPE_CHECKING:
    from dany.live.recorder import Recorder

DEFAULT_IN = f"{DEFAULT_HOST}:{DEFAULT_PORT}"
DEFAULT_OUT = f"{DEFAULT_HOST}:{DEFAULT_OUT_PORT}"
DEFAULT_VMC_IN = f"{DEFAULT_HOST}:{DEFAULT_VMC_PORT}"
FALLBACK_DEVICE_RATE = 48000  # when the device will not say its own rate
STATUS_EVERY_S = 1.0
WAIT_POLL_S = 0.1  # how often the main thread looks at the duration and the window


class _Unset:
    """Default of every option, so settings from --config can tell 'not given' from a value."""

    def __repr__(self) -> str:
        return "unset"


UNSET = _Unset()


@dataclass(frozen=True)
class _Option:
    dest: str
    default: Any
    type: Any
    flag: bool  # store_true, or --x / --no-x


def configure(p: argparse.ArgumentParser) -> None:
    """Add the options of `dany live`."""
    p.add_argument(
        "--osc-in",
        default=DEFAULT_IN,
        metavar="HOST:PORT",
        help=f"where to listen for /lead/joints, /ctl/* and /music/beat (default {DEFAULT_IN})",
    )
    p.add_argument(
        "--allow",
        metavar="HOST[,HOST...]",
        help="take OSC only from these hosts (default: any; the lead is whichever address sends first)",
    )
    p.add_argument(
        "--osc-out",
        default=DEFAULT_OUT,
        metavar="HOST:PORT[,HOST:PORT]",
        help=f"where to send /partner/joints and /engine/status (default {DEFAULT_OUT})",
    )
    rigs = p.add_argument_group("other rigs (docs/rigs.md)")
    rigs.add_argument(
        "--vmc-in",
        nargs="?",
        const=DEFAULT_VMC_IN,
        metavar="[HOST:]PORT",
        help=f"also take a VMC performer (VSeeFace, Virtual Motion Capture, Warudo...) on this port "
        f"(without a value: {DEFAULT_VMC_IN})",
    )
    rigs.add_argument(
        "--vmc-out",
        metavar="HOST:PORT[,HOST:PORT]",
        help=f"also send the partner as a VMC performer, to an avatar app (e.g. {DEFAULT_HOST}:{DEFAULT_VMC_OUT_PORT})",
    )
    rigs.add_argument(
        "--webcam",
        nargs="?",
        const="0",
        metavar="INDEX|VIDEO",
        help="also take the lead from a camera (OpenCV index, without a value 0) or a video file, by "
        "MediaPipe Pose (pip install 'dany[webcam]')",
    )
    rigs.add_argument(
        "--osc-map",
        type=Path,
        metavar="FILE.toml",
        help="read another OSC joint layout on --osc-in, as this map describes (docs/osc-maps/)",
    )
    p.add_argument(
        "--audio",
        metavar="DEVICE|none",
        help="sound-card input, by index or name (default: the default input; none: lead-only)",
    )
    p.add_argument("--music", type=Path, metavar="FILE", help="play this file through the audio path instead")
    p.add_argument("--play", action="store_true", help="with --music: also play it to the speakers")
    p.add_argument(
        "--follow-tempo",
        action="store_true",
        help="dance on a clock that follows the music's tempo (OSC beats, the file's or the sound card's): "
        "the partner steps faster where the music speeds up; its frames go out 24-38 a second",
    )
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--record", type=Path, metavar="OUT.npz", help="record the session (appended every 2 s)")
    p.add_argument(
        "--view", action="store_true", help="open a window with the couple dancing (in its own process)"
    )
    add_forecast_option(
        p,
        "send each unit's partner while the lead dances it, made from a guess of the lead's next unit: "
        "a unit (267 ms) less latency than lagged (docs/design.md, Forecast)",
    )
    p.add_argument("--duration", type=float, metavar="S", help="end the session after S seconds")
    p.add_argument("--quiet", action="store_true", help="no status line per second")
    add_troupe_option(p)
    add_model_options(p)
    options: dict[str, _Option] = {}
    # argparse has no public list of a parser's actions; _actions is stable across versions.
    for action in p._actions:
        longs = [s for s in action.option_strings if s.startswith("--")]
        if not longs or action.dest == "help":
            continue
        flag = action.nargs == 0 and (
            action.const is True or isinstance(action, argparse.BooleanOptionalAction)
        )
        options[longs[0][2:].replace("-", "_")] = _Option(action.dest, action.default, action.type, flag)
        action.default = UNSET
    p.add_argument("--config", type=Path, metavar="FILE.toml", help="settings file; flags override it")
    p.set_defaults(_live_options=options)


def _read_config(path: Path) -> dict[str, Any]:
    return read_toml(path, "--config")


def _convert(key: str, opt: _Option, value: Any, path: Path) -> Any:
    """A TOML value as the option's type; UserError naming the key when it does not fit."""
    bad = UserError(f"--config {path}: {key} = {value!r} is not a valid value")
    if opt.flag:
        if not isinstance(value, bool):
            raise bad
        return value
    if isinstance(value, bool):
        raise bad
    if opt.type is float and isinstance(value, int | float):
        return float(value)
    if opt.type is int and isinstance(value, int):
        return value
    if opt.type is Path and isinstance(value, str):
        return Path(value)
    if opt.type is None and isinstance(value, str | int):
        return str(value)  # e.g. audio = 3, a device index
    if opt.type is str and key == "lambda":  # lambda = 0.7, or one per partner: [0.2, 0.5]
        items = value if isinstance(value, list) else [value]
        if items and all(isinstance(v, int | float) and not isinstance(v, bool) for v in items):
            return ",".join(f"{v:g}" for v in items)
    raise bad


def resolve_settings(args: argparse.Namespace) -> argparse.Namespace:
    """Fill every option not given on the command line from --config, else its default."""
    options: dict[str, _Option] = args._live_options
    config: dict[str, Any] = {}
    if args.config is not None:
        config = _read_config(args.config)
        unknown = sorted(set(config) - set(options))
        if unknown:
            raise UserError(f"--config {args.config}: unknown setting {', '.join(unknown)}")
    for key, opt in options.items():
        if getattr(args, opt.dest) is UNSET:
            value = _convert(key, opt, config[key], args.config) if key in config else opt.default
            setattr(args, opt.dest, value)
    return args


def _check(args: argparse.Namespace) -> tuple[tuple[str, int], list[tuple[str, int]], frozenset[str] | None]:
    if args.follow_tempo and _lead_only(args):
        raise UserError(
            "--follow-tempo needs music to follow: --music FILE or a sound card, not --audio none"
        )
    try:
        listen = parse_address(args.osc_in, listen=True)
    except ValueError as exc:
        raise UserError(f"--osc-in {exc}") from exc
    from dany.live.osc_in import resolve_allow

    try:
        allow = resolve_allow(args.allow)
    except ValueError as exc:
        raise UserError(f"--allow {exc}") from exc
    check_seed(args.seed)
    try:
        destinations = parse_destinations(args.osc_out)
    except ValueError as exc:
        raise UserError(f"--osc-out {exc}") from exc
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise UserError(f"--duration must be a positive number of seconds, got {args.duration:g}")
    if args.record is not None:
        if args.record.suffix != ".npz":
            raise UserError(f"--record {args.record}: the recording must be a .npz file")
        check_out_file(args.record, "--record")
    if args.play and args.music is None:
        raise UserError("--play needs --music FILE")
    return listen, destinations, allow


@dataclass(frozen=True)
class _Rigs:
    """The other rigs asked for, checked."""

    vmc_in: tuple[str, int] | None
    vmc_out: list[tuple[str, int]]
    osc_map: Any  # an osc_map.OscMap, or None
    webcam: str | None

    def describe(self) -> str:
        parts = []
        if self.vmc_in is not None:
            parts.append("VMC in on {}:{}".format(*self.vmc_in))
        if self.webcam is not None:
            parts.append(f"webcam {self.webcam}")
        if self.osc_map is not None:
            parts.append(f"OSC map {self.osc_map.name}")
        if self.vmc_out:
            parts.append("VMC partner to " + ",".join(f"{h}:{p}" for h, p in self.vmc_out))
        return "".join(f", {p}" for p in parts)


def _check_rigs(args: argparse.Namespace) -> _Rigs:
    vmc_in = None
    if args.vmc_in is not None:
        try:
            vmc_in = parse_address(args.vmc_in, listen=True)
        except ValueError as exc:
            raise UserError(f"--vmc-in {exc}") from exc
    vmc_out = []
    if args.vmc_out is not None:
        try:
            vmc_out = parse_destinations(args.vmc_out)
        except ValueError as exc:
            raise UserError(f"--vmc-out {exc}") from exc
    osc_map = None
    if args.osc_map is not None:
        from dany.live.osc_map import load_osc_map

        osc_map = load_osc_map(args.osc_map)
    webcam = None if args.webcam is None else str(args.webcam).strip()
    if webcam is not None and not webcam.isdigit() and not Path(webcam).exists():
        raise UserError(f"--webcam {webcam}: no such video file (give a camera index such as 0, or a video)")
    return _Rigs(vmc_in, vmc_out, osc_map, webcam)


def _attach_rigs(receiver, rigs: _Rigs) -> tuple[list, Any, Any]:
    """The other rigs on the receiver: the OSC map's parser, the VMC port, the webcam's feed.
    (frame sinks for the sender, the webcam (not started), its feed); one-line errors."""
    from dany.live.osc_in import parse_datagram

    sinks: list = []
    webcam = feed = None
    try:
        if rigs.osc_map is not None:
            from dany.live.osc_map import OscMapDecoder

            receiver.handler.parse = OscMapDecoder(rigs.osc_map)
        if rigs.vmc_in is not None:
            from dany.live.vmc import open_vmc_input

            receiver.add_input(open_vmc_input(*rigs.vmc_in))
        if rigs.vmc_out:
            from dany.live.vmc import VmcSink

            try:
                sinks.append(VmcSink(rigs.vmc_out))
            except ValueError as exc:
                raise UserError(f"--vmc-out {exc}") from exc
        if rigs.webcam is not None:
            from dany.live.webcam import LocalFeed, Webcam

            feed = LocalFeed()
            webcam = Webcam(rigs.webcam, feed.send)
            receiver.add_input(feed.input())
    except BaseException:
        for sink in sinks:
            sink.close()
        if feed is not None:
            feed.close()
        receiver.handler.parse = parse_datagram
        raise
    return sinks, webcam, feed


def _device_rate(device: str | None) -> int:
    """The input device's own sample rate (the session resamples to 24 kHz)."""
    from dany.live.audio import load_sounddevice

    sd, _ = load_sounddevice()
    if sd is None:
        return FALLBACK_DEVICE_RATE
    name = None if device is None or device.strip().lower() in ("", "default") else device.strip()
    try:
        info = sd.query_devices(int(name) if name and name.isdigit() else name, "input")
        return int(info["default_samplerate"])
    except (sd.PortAudioError, ValueError, TypeError, KeyError):
        return FALLBACK_DEVICE_RATE


def _lead_only(args: argparse.Namespace) -> bool:
    """True when the session was asked for no music at all (`--audio none` and no --music)."""
    return args.music is None and args.audio is not None and args.audio.strip().lower() == "none"


def _open_audio(args: argparse.Namespace):
    from dany.engine.music.layout import SAMPLE_RATE
    from dany.live.audio import open_audio

    rate = SAMPLE_RATE if args.music is not None or _lead_only(args) else _device_rate(args.audio)
    # a file starts once the engine is warm (`_start_music`), so the show's track plays from its start
    source, note = open_audio(args.audio, args.music, rate, play=args.play, start_file=False)
    if note is not None:
        print(f"live: {note}", file=sys.stderr)
    return source


def _start_music(source) -> None:
    """Start a music file's feeding (and playing) now that the partner can dance to it."""
    from dany.live.audio import FileAudioSource, playback_note

    if isinstance(source, FileAudioSource):
        note = playback_note(source.start())
        if note is not None:
            print(f"live: {note}", file=sys.stderr)


class _Status:
    """The one-line status of a running session."""

    def __init__(self, session, sender) -> None:
        self.session, self.sender = session, sender

    def line(self) -> str:
        s = self.session.stats
        share = s.aligned / s.units if s.units else 0.0
        lead = "lead streaming" if self.session.stream.streaming else "waiting for the lead"
        extra = "".join(f", {n} {what}" for n, what in ((s.skipped, "skipped"), (s.errors, "errors")) if n)
        clamped = sum(self.session.inputs.stats.snapshot()["clamped"].values())
        tempo = self.session.tempo_bpm()
        if self.session.music is not None:
            lead += f" | music {tempo:.0f} BPM" if math.isfinite(tempo) else " | music: no pulse yet"
            lead += " (OSC beats)" if self.session.music.beats_heard else ""
            lead += f", pace {self.session.pace:.2f}x" if self.session.following else ""
        elif self.session.inputs.stats.snapshot()["accepted"].get("beat"):
            lead += f" | {BEAT_ADDRESS} ignored: no music input (--music FILE or a sound card)"
        return (
            f"live: {s.units} units ({share:.0%} aligned{extra}) | compute {s.median_compute_ms():.1f} ms"
            f" | dropped inputs {self.session.dropped_inputs()}{f', {clamped} controls clamped' if clamped else ''}"
            f" | sent {self.sender.sent_frames} frames{self.sender.detail()} | {lead}"
        )


def _on_sigterm(signum, frame) -> None:
    # The same orderly shutdown as Ctrl-C: unwind to run()'s finally.
    raise KeyboardInterrupt


def _wait(session, status: _Status, duration: float | None, quiet: bool, viewer=None) -> None:
    """Until the session ends, the duration is up or the window is closed; a status line a second."""
    end = None if duration is None else time.monotonic() + duration
    next_line = time.monotonic() + STATUS_EVERY_S
    while session.running:
        if end is not None and time.monotonic() >= end:
            return
        if viewer is not None:
            if viewer.error is not None:
                raise UserError(viewer.error)
            if not viewer.alive:
                return
        time.sleep(WAIT_POLL_S)
        if time.monotonic() >= next_line:
            next_line += STATUS_EVERY_S
            if not quiet:
                print(status.line(), file=sys.stderr, flush=True)


def _input_detail(session) -> str:
    """' (reason n, ...; n controls clamped)': why inputs were not used, and clamped controls."""
    from dany.live.lead_stream import DROP_KEYS

    snap = session.inputs.stats.snapshot()
    reasons = {**snap["rejected"], **snap["dropped"]}
    reasons.update({k: n for k, n in session.stream.stats.items() if k in DROP_KEYS and n})
    parts = [", ".join(f"{k} {n}" for k, n in sorted(reasons.items(), key=lambda kv: -kv[1]))]
    clamped = sum(snap["clamped"].values())
    parts.append(f"{clamped} controls clamped" if clamped else "")
    text = "; ".join(p for p in parts if p)
    return f" ({text})" if text else ""


def _summary(session, sender, recorder: Recorder | None) -> str:
    import numpy as np

    from dany.live.osc_out import PLACED_IN_TIME

    s = session.stats
    ms = np.asarray(list(s.compute_ms))
    timing = (
        f"compute median {np.median(ms):.1f} ms, p99 {np.percentile(ms, 99):.1f} ms"
        if len(ms)
        else "no units"
    )
    text = (
        f"live: {s.units} units, {sender.sent_frames} partner frames sent{sender.detail()}, {timing}, "
        f"{session.dropped_inputs()} dropped inputs{_input_detail(session)}"
    )
    broken = session.music.features.bad_samples if session.music is not None else 0
    if broken:
        text += f"; {broken} broken audio samples (not finite, or far past full scale) heard as silence"
    placed = sender.revised_frames + sender.late_revisions
    if placed:  # forecasting: frames made a unit early, placed against the lead of their instant
        text += f"; {sender.revised_frames} of {placed} {PLACED_IN_TIME}"
    if recorder is not None:
        text += (
            f"; recorded {recorder.units} units to {recorder.path}"
            if recorder.units
            else "; nothing to record"
        )
    return text


def run(args: argparse.Namespace) -> int:
    """Run the session until Ctrl-C, SIGTERM, --duration or the window closes; 0 when it ended cleanly."""
    resolve_settings(args)
    (host, port), destinations, allow = _check(args)
    rigs = _check_rigs(args)
    controls = controls_from(args)
    lambdas = lambdas_from(args)
    logging.basicConfig(level=logging.WARNING, format="live: %(message)s")

    from dany.engine.runtime.stream import StreamEngine, guidance_text
    from dany.live.osc_in import OscReceiver
    from dany.live.osc_out import PartnerSender
    from dany.live.recorder import Recorder
    from dany.live.session import LiveSession

    model = load_model(args)
    fps, unit_frames = model.cfg.fps, model.cfg.unit_frames
    engine = StreamEngine(
        model,
        controls,
        seed=args.seed,
        deadline_ms=1000.0 * unit_frames / fps,
        device=args.device,
        forecast=args.forecast,
        partners=args.partners,
        lambdas=lambdas if len(lambdas) > 1 else None,
        traced=True,  # graphs for the full window, made in the warm-up (engine/runtime/kernels.py)
    )
    receiver = OscReceiver(host, port, allow=allow)
    try:
        sinks, webcam, feed = _attach_rigs(receiver, rigs)
    except BaseException:
        receiver.close()
        raise
    try:
        sender = PartnerSender(destinations, fps, frame_sinks=sinks)
    except ValueError as exc:
        receiver.close()
        if webcam is not None:
            webcam.close()
            feed.close()
        raise UserError(f"--osc-out {exc}") from exc
    audio = None
    recorder = Recorder(args.record, fps, name=args.record.stem).start() if args.record else None
    if recorder is not None and recorder.recovered:
        print(f"live: {recorder.recovered}", file=sys.stderr, flush=True)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if main_thread else None
    # Ctrl-C stops the show even when a script started it in the background (which ignores SIGINT).
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler) if main_thread else None
    session = viewer = None
    try:
        if args.view:
            from dany.live.osc_in import Control
            from dany.live.view_process import ViewerProcess

            def on_lambda(lam: float) -> None:  # the window's [ and ], as /ctl/lambda
                receiver.controls.put(Control("lambda", lam, lam))

            viewer = ViewerProcess(fps, unit_frames, on_lambda=on_lambda).start()
        audio = _open_audio(args)
        if args.follow_tempo and audio is None:
            print("live: --follow-tempo: no music input, so the partner keeps its own pace", file=sys.stderr)
        elif args.follow_tempo and args.music is None:
            print(
                "live: --follow-tempo on the sound card's own beats: on real recordings they wander and "
                "follow a step in 6-8 s; beats sent to /music/beat are followed within 2 s (docs/design.md, Tempo)",
                file=sys.stderr,
            )
        session = LiveSession(
            engine,
            receiver.handler,
            sender=sender,
            audio=audio,
            recorder=recorder,
            observers=[viewer.show] if viewer is not None else [],
            follow_tempo=bool(args.follow_tempo) and audio is not None,
        )
        sender.start()
        session.start()
        session.ready.wait(60.0)
        _start_music(audio)
        receiver.start()
        if webcam is not None:
            webcam.start()
        bound = "{}:{}".format(*receiver.address)
        music = "lead-only" if audio is None else audio.description
        troupe = f"{args.partners} partners, " if args.partners > 1 else ""
        print(
            f"live: listening on {bound}, partner to {args.osc_out}{rigs.describe()}, {music}, "
            f"{troupe}lambda {','.join(f'{x:g}' for x in lambdas)}, {controls.steps} steps, "
            f"{guidance_text(session.engine.model, controls)}, "
            f"{'each unit made a unit ahead (forecast)' if args.forecast else 'lagged (--no-forecast)'}",
            file=sys.stderr,
            flush=True,
        )
        _wait(session, _Status(session, sender), args.duration, args.quiet, viewer)
    except KeyboardInterrupt:
        pass
    finally:
        if main_thread:
            # A second Ctrl-C or SIGTERM must not cut the last flush short.
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        if webcam is not None:
            webcam.close()
            feed.close()
        receiver.close()
        if session is not None:
            session.stop()
        if viewer is not None:
            viewer.close()
        sender.close(drain=True, timeout=2.0)
        if audio is not None:
            audio.close()
        try:
            if recorder is not None:
                recorder.close()
        except OSError as exc:
            kept = f"; what was recorded stays in {recorder.chunks}, recovered at the next start"
            print(f"live: error: cannot write {args.record}: {exc}{kept}", file=sys.stderr)
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
            signal.signal(signal.SIGINT, previous_int)
    if session is not None:
        print(_summary(session, sender, recorder), file=sys.stderr, flush=True)
    return 0
