"""`dany generate`: a partner for a recorded lead, offline, with the stream engine's code."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from dany.engine.errors import UserError
from dany.engine.runtime.controls import KNOB, KNOBS, MAX_PARTNERS, Controls
from dany.live.commands.common import check_at_least, check_out_file, check_seed, warn

EVERY_CORE = os.cpu_count() or 1  # `dany evaluate`'s threads: its partners are batched, wide enough to share


def add_model_options(p: argparse.ArgumentParser, *, lam: bool = True, batched: bool = False) -> None:
    """Options shared by the commands that run the model (lam=False: the command sets lambda;
    batched: it runs many partners in one pass, so its model calls use every core by default)."""
    p.add_argument("--checkpoint", type=Path, help="model file (default: the shipped default model)")
    for knob in KNOBS:
        if knob.field == "lam" and not lam:
            continue
        if knob.field == "lam":  # a troupe: one lambda per partner
            p.add_argument(
                f"--{knob.name}",
                dest=knob.field,
                type=str,
                default=f"{knob.default:g}",
                metavar="X[,X...]",
                help=f"{knob.help}, {knob.range_text} (default {knob.default:g}); with --partners, one "
                "for all or one per partner (0.2,0.5,0.8)",
            )
            continue
        p.add_argument(
            f"--{knob.name}",
            dest=knob.field,
            type=knob.kind,
            default=knob.default,
            metavar="N" if knob.kind is int else "X",
            help=f"{knob.help}, {knob.range_text} (default {knob.default:g})",
        )
    p.add_argument("--no-guidance", action="store_true", help="one joint-condition pass instead of four")
    p.add_argument(
        "--exact-guidance",
        action="store_true",
        help="compose guidance from DMTD's condition variants (3 rows a draft) even where the model's "
        "distilled DMTD does it in one (its alpha and chi; the default there)",
    )
    p.add_argument(
        "--unpinned",
        action="store_true",
        help="let DMTD refine aligned units too, as the paper (default: they keep the lead's codes exactly)",
    )
    threads = f"every core, {EVERY_CORE} here; its partners are batched" if batched else "1: lowest latency"
    p.add_argument(
        "--threads",
        type=int,
        default=EVERY_CORE if batched else 1,
        help=f"torch CPU threads (default {threads})",
    )
    p.add_argument("--device", default="cpu", help="cpu or cuda")


FORECAST = True  # the commands' default: each unit's partner made a unit ahead (docs/design.md, Forecast)


def add_forecast_option(p: argparse.ArgumentParser, what: str) -> None:
    """--forecast (the default) / --no-forecast, the lagged partner; `what` says what it does here."""
    p.add_argument(
        "--forecast",
        action=argparse.BooleanOptionalAction,
        default=FORECAST,
        help=f"{what} (default); --no-forecast: the lagged partner, each unit made once the lead has danced it",
    )


def add_troupe_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--partners",
        type=int,
        default=1,
        metavar="N",
        help=f"a troupe: N partners around the lead, each its own seed (--seed + i) and lambda, in one "
        f"batched pass, 1..{MAX_PARTNERS} (default 1)",
    )


def lambdas_from(args: argparse.Namespace) -> list[float]:
    """--lambda as numbers (one, or one per partner); a one-line user error otherwise."""
    text = str(args.lam)
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        values = []
    if not values:
        raise UserError(f"--lambda must be a number or numbers separated by commas, got {text!r}")
    for value in values:
        try:
            KNOB["lam"].check(value)
        except ValueError as exc:
            raise UserError(str(exc)) from exc
    partners = getattr(args, "partners", 1)
    if not 1 <= partners <= MAX_PARTNERS:
        raise UserError(f"--partners must lie in 1..{MAX_PARTNERS}, got {partners}")
    if len(values) not in (1, partners):
        raise UserError(f"--lambda: give one value or one per partner ({partners}), got {len(values)}")
    return values


def controls_from(args: argparse.Namespace) -> Controls:
    """The Controls the options ask for; a value out of range is a one-line user error."""
    values = {k.field: getattr(args, k.field) for k in KNOBS if hasattr(args, k.field)}
    if "lam" in values:
        values["lam"] = lambdas_from(args)[0]
    try:
        return Controls(
            **values,
            guidance=not args.no_guidance,
            distilled=not args.exact_guidance,
            pin_aligned=not getattr(args, "unpinned", False),
        )
    except ValueError as exc:
        raise UserError(str(exc)) from exc


def load_model(args: argparse.Namespace):
    """The DanyModel of --checkpoint, with --threads and --device checked (one-line errors)."""
    check_at_least(args.threads, 1, "--threads")
    import torch

    from dany.engine.model.danymodel import DanyModel
    from dany.engine.runtime.device import resolve_device

    resolve_device(args.device)
    torch.set_num_threads(args.threads)
    return DanyModel.load(args.checkpoint)


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--lead", type=Path, required=True, help="lead motion: BVH, dany .npz or AIST-M file")
    p.add_argument(
        "--aist-m",
        action="store_true",
        help="--lead is a trusted AIST-M pickle (.pkl/.npy): read it (a pickle can run code; never for a .npz)",
    )
    p.add_argument("--music", type=Path, help="music file (default: the file's own music, else lead-only)")
    p.add_argument(
        "--percussion", action="store_true", help="use a percussion track on the lead's footwork beat"
    )
    p.add_argument(
        "--follow-tempo",
        action="store_true",
        help="with --music: dance on a clock that follows the music's tempo, so the partner steps faster "
        "where the music speeds up (as `dany live --follow-tempo`)",
    )
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument(
        "--out", type=Path, required=True, help="output .npz (lead, partner, aligned, fps, joint_names)"
    )
    p.add_argument("--joint-map", type=Path, help="JSON joint map for a BVH skeleton dany does not know")
    add_forecast_option(p, "as `dany live` makes it: each unit's partner from the lead's forecast codes")
    add_troupe_option(p)
    add_model_options(p)


def run(args: argparse.Namespace) -> int:
    controls = controls_from(args)
    lambdas = lambdas_from(args)
    check_seed(args.seed)
    if args.follow_tempo and args.music is None:
        raise UserError("--follow-tempo needs --music FILE: the clock follows that recording's beats")
    if args.out.suffix != ".npz":
        raise UserError(f"{args.out}: the output must be a .npz file")
    check_out_file(args.out)
    import time

    from tqdm import tqdm

    from dany.engine.motion.files import load_take, save_take, stature_notice
    from dany.engine.music.features import MusicConfig, load_audio
    from dany.engine.music.layout import SAMPLE_RATE
    from dany.engine.music.takemusic import features_for, offline_beats, recording_features
    from dany.engine.runtime.offline import generate, generate_in_tempo, troupe_of
    from dany.engine.runtime.stream import guidance_text

    model = load_model(args)
    take = load_take(args.lead, model.cfg.fps, joint_map=args.joint_map, allow_pickle=args.aist_m)
    f = model.cfg.unit_frames
    if len(take) < f:
        raise UserError(
            f"{args.lead}: the lead has {len(take)} frames at {take.fps:g} fps, "
            f"at least one unit ({f} frames) is needed"
        )
    if (notice := stature_notice(take.lead)) is not None:
        warn("generate", f"{args.lead}: {notice}")
    audio = None
    if args.follow_tempo:  # the clock follows the file's beats, those of its beat column
        audio = load_audio(args.music, SAMPLE_RATE)
        beats = offline_beats(audio, SAMPLE_RATE, model.cfg.fps)
        take.music = recording_features(audio, MusicConfig(fps=int(round(take.fps))), len(take), beats)
    elif args.music or args.percussion:
        take.music = features_for(take, args.music)
    bar = tqdm(total=-(-len(take) // f), desc="generating", unit="unit", leave=False)

    def progress(k: int, n: int) -> None:
        bar.total = n  # on model time the clock sets how many units there are
        bar.update(1)

    options = dict(
        seed=args.seed,
        device=args.device,
        forecast=args.forecast,
        partners=args.partners,
        lambdas=lambdas,
        progress=progress,
    )
    started = time.perf_counter()
    clock = None
    if audio is not None:
        partner, aligned, results, clock = generate_in_tempo(
            model, take.lead, audio, beats, controls, **options
        )
    else:
        partner, aligned, results = generate(model, take.lead, take.music, controls, **options)
    bar.close()
    took = time.perf_counter() - started
    take.partner, take.aligned = partner, aligned
    troupe = troupe_of(results, len(take), clock)
    extra = {}
    if troupe is not None:
        take.troupe, take.troupe_aligned = troupe.partners, troupe.aligned
        extra["lambdas"] = troupe.lambdas
    save_take(args.out, take, **extra)
    music = "music" if take.music is not None else "no music (lead-only guidance)"
    if troupe is not None:
        music += f", {args.partners} partners (lambda {', '.join(f'{x:g}' for x in troupe.lambdas)})"
    if args.forecast:
        errors = [r.forecast_error_mm for r in results if r.forecast_error_mm == r.forecast_error_mm]
        if errors:
            music += f", forecast (lead forecast error {sum(errors) / len(errors):.0f} mm)"
    if clock is not None:
        music += (
            f", on a clock following the music's tempo ({clock.rates.min():.2f}-{clock.rates.max():.2f}x)"
        )
    music += f", {guidance_text(model, controls)}"
    print(
        f"wrote {args.out}: {len(take)} frames ({take.duration:.1f} s) at {take.fps:g} fps, {music}, "
        f"{aligned.mean():.0%} aligned, {took:.2f} s ({take.duration / took:.0f}x real time)"
    )
    return 0
