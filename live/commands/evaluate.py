"""`dany evaluate`: the paper's metrics, duet metrics, baselines and the lambda study on held-out takes."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

from dany.engine.errors import UserError
from dany.engine.evaluation import SAMPLES
from dany.live.commands.common import check_out_dir, check_seed
from dany.live.commands.generate import add_forecast_option, add_model_options, controls_from, load_model

if TYPE_CHECKING:
    import numpy as np

    from dany.engine.evaluation.evaluate import EvalConfig
    from dany.engine.motion.take import Take

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "data" / "cmu_salsa"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data",
        type=Path,
        default=DEFAULT_DATA,
        help="folder of pairs: CMU BVH pairs, dany .npz pairs or AIST-M (default: the training data)",
    )
    p.add_argument(
        "--train-data",
        type=Path,
        default=DEFAULT_DATA,
        help="the model's training data: what --held-out refers to and NN retrieval draws from",
    )
    p.add_argument(
        "--held-out",
        help="comma-separated take names to evaluate on, or 'all' (default: the checkpoint's held-out list)",
    )
    p.add_argument(
        "--lambdas", default="0,0.2,0.5,0.6,0.8,1", help="lambda study values (default %(default)s)"
    )
    p.add_argument(
        "--samples",
        type=int,
        default=SAMPLES,
        help="seeds per stochastic method, each copying the lead under its own lambda phase (default "
        "%(default)s; MFID needs 6 or more to be steady)",
    )
    p.add_argument(
        "--music",
        type=Path,
        help="music file the held-out takes are danced to (from its start; takes with their own music keep "
        "it); adds the music study: beat alignment against the music, a shifted-beat null and the partner "
        "without music (default: percussion on the couple's footwork beat, no music study)",
    )
    p.add_argument(
        "--tempo-step",
        type=float,
        metavar="RATE",
        help="tempo following: each held-out take danced there and back, the music RATE times faster from "
        "0.4 and from 0.6 of it, each paired with the same partner without the step; steps counted from "
        "the step, as live and on the clock that follows the beats (default with --music: 1.25; "
        "without --music the takes' percussion steps, only when asked; 1: skip)",
    )
    p.add_argument(
        "--tempo-varispeed",
        action="store_true",
        help="tempo following: the music steps by playing faster, its pitch with it (a DJ's pitch fader), "
        "instead of rendered again (percussion) or stretched by the phase vocoder (--music)",
    )
    p.add_argument(
        "--tempo-lead",
        action="store_true",
        help="tempo following: the lead dances RATE times faster from the step too, as a lead who hears it",
    )
    p.add_argument(
        "--methods",
        help="comma-separated methods (default: all: the baselines, dany, its ablations and real_partner)",
    )
    p.add_argument(
        "--max-frames", type=int, default=1200, help="cut takes to this many frames (default 1200)"
    )
    p.add_argument(
        "--segment-frames",
        type=int,
        default=120,
        help="FID_k/FID_g/Div/GenDiv on windows this long; 0: whole takes, as Bailando (default 120)",
    )
    p.add_argument("--segment-hop", type=int, default=30, help="frames between windows (default 30)")
    p.add_argument("--seed", type=int, default=0, help="first noise seed (default 0)")
    add_forecast_option(p, "DanY makes each unit a unit ahead from a guess of the lead, as `dany live`")
    p.add_argument("--out", type=Path, required=True, help="output folder: metrics.json, report.md, PNGs")
    add_model_options(p, lam=False, batched=True)


def _floats(text: str, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError as exc:
        raise UserError(f"{what}: not a comma-separated list of numbers: {text!r}") from exc
    if not values or any(math.isnan(v) or not 0.0 <= v <= 1.0 for v in values):
        raise UserError(f"{what}: values must lie in [0, 1], got {text!r}")
    return values


def _config(args: argparse.Namespace) -> EvalConfig:
    from dany.engine.evaluation.evaluate import METHODS, EvalConfig

    if args.methods is None:
        methods = METHODS
    else:
        methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    unknown = sorted(set(methods) - set(METHODS))
    if unknown or not methods:
        raise UserError(
            f"--methods: unknown {', '.join(unknown) or '(none given)'}; choose from {', '.join(METHODS)}"
        )
    if args.samples < 1:
        raise UserError("--samples must be at least 1")
    if args.max_frames < 16:
        raise UserError("--max-frames must be at least 16")
    if args.segment_frames < 0 or (args.segment_frames and args.segment_frames < 16) or args.segment_hop < 1:
        raise UserError("--segment-frames must be 0 or at least 16, and --segment-hop at least 1")
    controls = controls_from(args)
    check_seed(args.seed)
    return EvalConfig(
        lambdas=_floats(args.lambdas, "--lambdas"),
        samples=args.samples,
        methods=methods,
        controls=controls,
        max_frames=args.max_frames,
        segment_frames=args.segment_frames,
        segment_hop=args.segment_hop,
        seed=args.seed,
        forecast=args.forecast,
    )


def _json_ready(value: object) -> object:
    """NaN (an undefined metric) as null, so metrics.json is strict JSON."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    return value


def _same(a: Path, b: Path) -> bool:
    return a.resolve() == b.resolve()


def select_held_out(
    args: argparse.Namespace, takes: list[Take], checkpoint_held_out: list[str] | None
) -> tuple[list[Take], str]:
    """The takes to evaluate on and a sentence saying why they are held out."""
    names = [t.name for t in takes]
    if args.held_out:
        if args.held_out.strip() == "all":
            return takes, "All takes of --data, as asked with --held-out all."
        wanted = [h.strip() for h in args.held_out.split(",") if h.strip()]
        unknown = sorted(set(wanted) - set(names))
        if unknown:
            raise UserError(
                f"--held-out: no take {', '.join(unknown)} in {args.data} (takes: {', '.join(names)})"
            )
        return [t for t in takes if t.name in wanted], "Named with --held-out."
    if not _same(args.data, args.train_data):
        return takes, f"{args.data} is not the training data ({args.train_data}): all its takes are held out."
    if not checkpoint_held_out:
        raise UserError(
            "the checkpoint has no held-out list and --data is its training data; name the held-out takes "
            "with --held-out (or --held-out all to score every take, training takes included)"
        )
    chosen = [t for t in takes if t.name in checkpoint_held_out]
    if not chosen:
        raise UserError(
            f"none of the checkpoint's held-out takes ({', '.join(checkpoint_held_out)}) is in {args.data}"
        )
    return chosen, "From the checkpoint's held-out list (never seen in training)."


def _load_folder(folder: Path, fps: float, what: str) -> list[Take]:
    from dany.engine.training.dataset import load_takes

    if not folder.is_dir():
        raise UserError(f"{what} {folder}: no such folder")
    return load_takes(folder, fps)


def _recording(path: Path, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """--music's audio (SAMPLE_RATE) and its beats (frames at fps) by librosa's offline tracker."""
    from dany.engine.music.features import load_audio
    from dany.engine.music.layout import SAMPLE_RATE
    from dany.engine.music.takemusic import offline_beats

    audio = load_audio(path, SAMPLE_RATE)
    return audio, offline_beats(audio, SAMPLE_RATE, fps)


def _music_study(
    args: argparse.Namespace,
    model,
    takes: list[Take],
    train: list[Take],
    cfg: EvalConfig,
    recording: tuple[np.ndarray, np.ndarray] | None,
) -> dict:
    """Music beats per take (offline tracker on --music, else the take's beat column), the study, the tracker F1."""
    from dany.engine.evaluation.evaluate import music_study
    from dany.engine.evaluation.metrics import beat_frames
    from dany.engine.music.layout import BEAT

    fps = model.cfg.fps
    tracker = None
    if recording is not None:
        audio, reference = recording
        beats = [reference for _ in takes]
        tracker = _tracker_f1(audio, reference, fps, args.tempo_step)
    else:
        beats = [beat_frames(t.music[:, BEAT]) for t in takes]
    study = music_study(model, takes, beats, train, cfg, device=args.device)
    study["tracker"] = tracker
    study["music"] = str(args.music) if args.music else "the takes' own"
    return study


def _tempo_study(
    args: argparse.Namespace,
    model,
    takes: list[Take],
    cfg: EvalConfig,
    recording: tuple[np.ndarray, np.ndarray] | None,
    progress,
) -> dict:
    """`tempo_following` over the held-out takes, on --music (librosa's beats) or each take's percussion."""
    from dany.engine.evaluation.tempo_following import (
        change_points,
        percussion_piece,
        recording_piece,
        tempo_following,
    )
    from dany.engine.music.layout import SAMPLE_RATE

    rate, fps = args.tempo_step, model.cfg.fps
    pieces = []
    for take in takes:
        frames = 3 * len(take.lead)  # danced there and back
        changes = change_points(frames, fps)
        vari = args.tempo_varispeed
        if recording is None:
            pieces.append(percussion_piece(take, frames, changes, rate, SAMPLE_RATE, varispeed=vari))
        else:
            pieces.append(
                recording_piece(*recording, frames, fps, changes, rate, SAMPLE_RATE, varispeed=vari)
            )
    study = tempo_following(
        model, takes, pieces, rate, cfg, device=args.device, lead_steps=args.tempo_lead, progress=progress
    )
    study["music"] = str(args.music) if args.music else "percussion on each couple's footwork beat"
    study["stepped_by"] = (
        "varispeed (the pitch moves with the tempo)"
        if args.tempo_varispeed
        else ("rendering again" if args.music is None else "the phase vocoder (pitch kept)")
    )
    study["lead"] = "dances faster from the step too" if args.tempo_lead else "as recorded"
    return study


def _tracker_f1(audio: np.ndarray, reference: np.ndarray, fps: float, rate: float) -> dict:
    """The streaming tracker's beats (as a sound card hears the recording) against librosa's offline
    ones, over the whole recording and, with a tempo step, over the recording played `rate` times
    faster from its middle (the reference: librosa's beats moved with the music)."""
    import numpy as np

    from dany.engine.evaluation.musicality import (
        beat_f1,
        stepped_beats,
        tempo_heard_after,
        tempo_stepped,
        tracked_tempo,
    )
    from dany.engine.music.features import MusicConfig
    from dany.engine.music.layout import SAMPLE_RATE

    config = MusicConfig(fps=int(round(fps)))

    def score(samples: np.ndarray, beats: np.ndarray) -> tuple[dict, np.ndarray]:
        heard, tempo = tracked_tempo(samples, config)
        p, r, f1 = beat_f1(heard / fps, np.asarray(beats) / fps)
        return {"precision": p, "recall": r, "f1": f1, "seconds": len(samples) / SAMPLE_RATE}, tempo

    whole, _ = score(audio, reference)
    tracker = {**whole, "reference": "librosa"}
    if rate != 1.0:
        change = len(audio) / SAMPLE_RATE / 2
        stepped = tempo_stepped(audio, SAMPLE_RATE, change, rate)
        scored, tempo = score(stepped, stepped_beats(reference, change * fps, rate))
        heard_s = tempo_heard_after(tempo, fps, change, rate)
        tracker["stepped"] = {"rate": rate, **scored, "tempo_heard_s": None if np.isnan(heard_s) else heard_s}
    return tracker


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from dany.engine.evaluation.evaluate import evaluate
    from dany.engine.evaluation.report import markdown, plot_lambda, plot_partner, plot_tempo
    from dany.engine.model.danymodel import DEFAULT_MODEL
    from dany.engine.music.takemusic import features_for

    cfg = _config(args)
    if args.tempo_step is None:
        args.tempo_step = 1.25 if args.music is not None else 1.0
    if not (args.tempo_step == 1.0 or 0.5 <= args.tempo_step <= 2.0):
        raise UserError(f"--tempo-step {args.tempo_step}: give a rate in 0.5..2 (1: no tempo study)")
    if args.tempo_step == 1.0 and (args.tempo_varispeed or args.tempo_lead):
        raise UserError(
            "--tempo-varispeed and --tempo-lead shape the tempo study: give --tempo-step RATE too"
        )
    if args.music is not None and not args.music.is_file():
        raise UserError(f"--music {args.music}: no such file")
    check_out_dir(args.out)
    model = load_model(args)
    ckpt_held_out = model.held_out
    fps = model.cfg.fps

    takes = _load_folder(args.data, fps, "--data")
    test, note = select_held_out(args, takes, ckpt_held_out)
    solo = [t.name for t in test if t.partner is None]
    if solo:
        raise UserError(f"held-out takes without a partner cannot be scored: {', '.join(solo)}")
    own_music = [t.name for t in test if t.music is not None]
    for take in test:
        if take.music is None:
            take.music = features_for(take, args.music)
    music = f"{args.music}" if args.music else "the takes' own, else percussion on the couple's footwork beat"

    train: list[Take] = []
    if "nn_retrieval" in cfg.methods:
        pool = (
            takes if _same(args.data, args.train_data) else _load_folder(args.train_data, fps, "--train-data")
        )
        excluded = {*(ckpt_held_out or []), *(t.name for t in test if _same(args.data, args.train_data))}
        train = [t for t in pool if t.name not in excluded and t.partner is not None]
        if not train:
            raise UserError(
                f"NN retrieval: no training pairs left in {args.train_data} once held-out takes "
                "are removed (pass --train-data or leave nn_retrieval out of --methods)"
            )

    print(f"evaluating on {', '.join(t.name for t in test)}: {note}")
    bar = tqdm(total=1, desc="evaluating", unit="run", leave=False)

    def progress(done: int, total: int, label: str) -> None:
        bar.total = total
        bar.n = done
        bar.set_postfix_str(label, refresh=True)

    try:
        results = evaluate(model, test, train, cfg, device=args.device, progress=progress)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    finally:
        bar.close()
    gen = results["generation"]
    if gen["wall_s"] > 0:
        print(
            f"generated {gen['partner_s']:.0f} s of partners (DanY and ablations, every lambda and seed) "
            f"in {gen['wall_s']:.1f} s: {gen['realtime_factor']:.0f}x real time"
        )
    recording = _recording(args.music, fps) if args.music is not None else None
    if args.music is not None or own_music:
        print("music study: the partner's beats against the music's, a shifted null, and without music")
        results["music"] = _music_study(args, model, test, train, cfg, recording)
    if args.tempo_step != 1.0:
        print(f"tempo following: the music {args.tempo_step:g}x faster from 0.4 and 0.6 of each lead")
        bar = tqdm(total=1, desc="tempo following", unit="run", leave=False)
        try:
            results["tempo"] = _tempo_study(args, model, test, cfg, recording, progress)
        finally:
            bar.close()
    results["settings"].update(
        held_out_note=note,
        music=music,
        checkpoint=str(args.checkpoint or DEFAULT_MODEL),
        data=str(args.data),
        train_takes=[t.name for t in train],
    )
    args.out.mkdir(exist_ok=True)
    results["plots"] = plot_lambda(results, args.out)
    results["partner_plots"] = plot_partner(results, args.out)
    results["tempo_plots"] = plot_tempo(results, args.out)
    (args.out / "metrics.json").write_text(json.dumps(_json_ready(results), indent=2, allow_nan=False) + "\n")
    (args.out / "report.md").write_text(markdown(results))
    n_plots = sum(len(results[k]) for k in ("plots", "partner_plots", "tempo_plots"))
    print(f"wrote {args.out / 'metrics.json'}, {args.out / 'report.md'} and {n_plots} plots")
    return 0
