"""More training pairs from the same takes: time warps, and music of several kinds fitted to each.

The diffusion stages learn from whole-take variants, encoded once (`CodeWindows`):
every take is also danced at the rates of `TIME_WARPS`, and each version carries
several soundtracks on its own footwork beat grid: the rendered kick/hi-hat, each
training recording fitted to the grid (`fitting.fit_to_grid`) from a random beat,
at a random gain, alone and with the percussion mixed in, and pieces synthesised on
the grid with kits of their own (`groove`): one as drawn, one varispeed (its pitch
moved with the dance's rate, as a DJ's pitch fader moves it). Feature
extraction and the phase vocoder take minutes, so the variants are cached in the
run folder and `dany train` resumes without redoing them.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dany.engine.errors import AudioError
from dany.engine.motion.take import Take
from dany.engine.motion.timewarp import FASTEST, SLOWEST, warp_take
from dany.engine.music.beatgrid import beat_grid, render_percussion
from dany.engine.music.features import MusicConfig, load_audio, music_features
from dany.engine.music.fitting import TrackBeats, fit_to_grid
from dany.engine.music.groove import Kit, render_groove

TIME_WARPS = (SLOWEST, 0.9, 1.0, 1.12, FASTEST)  # the same dance slower and faster
OVER_PERCUSSION = (False, True)  # each recording alone, and mixed over the percussion


@dataclass(frozen=True)
class VariantConfig:
    time_warps: tuple[float, ...] = TIME_WARPS
    seed: int = 0
    grooves: int = 1  # synthesised pieces per version, each with a kit of its own
    varispeed_grooves: int = 1  # the same, their pitch moved with the version's rate

    def soundtracks(self, n_tracks: int) -> int:
        """How many soundtracks each version carries (what `_soundtracks` makes)."""
        return 1 + len(OVER_PERCUSSION) * n_tracks + self.grooves + self.varispeed_grooves


def _soundtracks(
    take: Take, tracks: Sequence[TrackBeats], rng: np.random.Generator, rate: float, cfg: VariantConfig
) -> list[np.ndarray]:
    """Audio soundtracks on the take's footwork beat (the take danced at `rate`): percussion, each
    track alone and over percussion, then the synthesised pieces (the last ones varispeed)."""
    music = MusicConfig(fps=int(round(take.fps)))
    grid = beat_grid(take.lead, take.partner, take.fps)
    percussion = render_percussion(grid.beat_times, take.duration, music.sample_rate)
    out = [percussion]
    for track in tracks:
        for with_percussion in OVER_PERCUSSION:
            beat = int(rng.integers(0, len(track.beat_times)))
            audio = fit_to_grid(track, grid, take.duration, first_beat=beat) * rng.uniform(0.4, 1.0)
            if with_percussion:
                audio = audio + rng.uniform(0.3, 0.7) * percussion
            out.append(audio.astype(np.float32))
    for speed in (1.0,) * cfg.grooves + (rate,) * cfg.varispeed_grooves:
        kit = Kit.draw(rng)
        out.append(render_groove(grid.beat_times, take.duration, music.sample_rate, kit, speed=speed))
    return out


def _track(path: str | Path, rate: int) -> TrackBeats:
    try:
        return TrackBeats.track(load_audio(path, rate), rate)
    except AudioError as exc:
        message = str(exc)
        raise AudioError(message if message.startswith(str(path)) else f"{path}: {message}") from exc


def training_variants(
    takes: Sequence[Take],
    tracks: Sequence[str | Path],
    cache: Path | None,
    cfg: VariantConfig = VariantConfig(),
    progress=None,
) -> list[Take]:
    """Every take at every warp rate, once per soundtrack (lead and partner arrays shared)."""
    cache_file = None
    if cache is not None:
        key = hashlib.sha1(
            repr(([(t.name, len(t)) for t in takes], [str(p) for p in tracks], cfg)).encode()
        ).hexdigest()[:12]
        cache_file = cache / f"music-variants-{key}.npz"
    stored = dict(np.load(cache_file)) if cache_file is not None and cache_file.exists() else {}
    rate = MusicConfig(fps=int(round(takes[0].fps))).sample_rate if takes else 24000
    beats = [_track(p, rate) for p in tracks]
    out: list[Take] = []
    new = {}
    jobs = [(take, r) for take in takes for r in cfg.time_warps]
    for i, (take, r) in enumerate(jobs):
        warped = warp_take(take, r)
        rng = np.random.default_rng((cfg.seed, i))  # the same draws whether or not some are cached
        sounds = None
        for s in range(cfg.soundtracks(len(beats))):
            name = f"{warped.name}#{s}"
            if name not in stored:
                if sounds is None:
                    sounds = _soundtracks(warped, beats, rng, r, cfg)
                mcfg = MusicConfig(fps=int(round(warped.fps)))
                new[name] = music_features(sounds[s], mcfg, n_frames=len(warped))
            music = stored.get(name, new.get(name))
            out.append(Take(name, warped.lead, warped.fps, warped.partner, music=music))
        if progress is not None:
            progress(i + 1, len(jobs))
    if cache_file is not None and new:
        cache.mkdir(parents=True, exist_ok=True)
        tmp = cache_file.with_suffix(".tmp.npz")
        np.savez(tmp, **{**stored, **new})
        tmp.replace(cache_file)
    return out
