"""The paper's 419-d music features, one row per motion frame, offline and streaming.

Layout per frame: MFCC 20 | chroma 12 | onset strength 1 | onset peak 1 |
tempogram 384 | beat 1. Every feature is causal, so a live engine and an offline
run see the same numbers:

- Motion frame t owns audio [t*hop, (t+1)*hop) with hop = sample_rate / fps, and
  its spectrum is the n_fft window that *ends* at (t+1)*hop (zeros before the
  start). Frame t is complete as soon as its last sample has arrived.
- One power STFT feeds everything: a log-mel spectrogram gives MFCC (librosa's
  DCT) and onset strength (mean positive log-mel difference to the previous
  frame, librosa's spectral flux with lag 1); chroma is librosa's chroma_stft
  filter bank on the same STFT with tuning fixed at 0. The paper names the CQT
  chroma; chroma_stft is used because the CQT's long low-octave windows and
  centred multirate frames do not stream, and its cost would dominate a unit.
- The tempogram row of frame t is librosa's tempogram (Hann window, max-norm)
  of the trailing 384 onset-strength frames ending at t.
- Onset peak: frame t is an onset when its strength is the largest of the last
  `peak_window_s`, exceeds their mean by `peak_delta` times the largest strength
  in the tempogram window, and no onset was marked in the last `peak_wait_s`.
  There is no look-ahead, so the mark lands on the frame where the flux first
  peaks, not later.
- Beat: `beattracker.BeatTracker`, a beat clock locked to a comb over the trailing
  onset strengths at the tempogram's tempo (its docstring says how, and how it meets
  librosa's offline tracker). There are no beats until the tempogram has a period.

The offline function runs the streaming extractor over the whole signal, so the
two agree to float rounding from frame 0, whatever the chunk sizes.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import librosa
import numpy as np
import scipy.sparse
import soundfile as sf
import soxr

from dany.engine.errors import AudioError
from dany.engine.music.beattracker import BeatTracker
from dany.engine.music.layout import MUSIC_DIM, N_MFCC, SAMPLE_RATE, TEMPOGRAM_FRAMES

AUDIO_SUFFIXES = (".wav", ".ogg", ".flac", ".mp3", ".m4a", ".aiff", ".aif")  # what load_audio reads
MAX_SAMPLE = 1e3  # |sample| beyond this (full scale is 1) is a broken input, not sound
_OFFLINE_BLOCK_FRAMES = 1024  # frames per block offline: bounds the STFT matrix to ~16 MB


@dataclass(frozen=True)
class MusicConfig:
    """Audio rate, motion frame rate and the analysis settings of the 419-d features.

    sample_rate must be a multiple of fps so one hop is exactly one motion frame;
    24000 Hz suits 24, 25, 30 and 60 fps (hops 1000, 960, 800, 400).
    """

    sample_rate: int = SAMPLE_RATE
    fps: int = 30
    n_fft: int = 2048
    n_mels: int = 128
    db_floor: float = -80.0  # log-mel floor (dB re 1.0): digital silence then reads as quiet, not -inf
    tempogram_window: str = "hann"
    peak_window_s: float = 0.1
    peak_delta: float = 0.07
    peak_wait_s: float = 0.1
    min_bpm: float = 40.0
    max_bpm: float = 240.0
    start_bpm: float = 120.0
    tempo_smoothing: float = 0.9  # per-frame weight of the old tempogram in the tempo estimate
    # the tracker's tempo weighs the onsets from 1 now to 0 this long ago (at most the tempogram's)
    tempo_window_s: float = 9.0
    comb_beats: int = 8  # teeth of the beat comb
    comb_decay: float = 0.9  # weight of each older tooth
    phase_gain: float = 0.4  # share of the comb's offset the beat clock takes at each beat
    lock_window: float = 0.2  # how far (periods) either way the clock looks for its beat
    relock_ratio: float = 1.5  # a comb elsewhere this much stronger than the clock's ...
    relock_beats: int = 4  # ... on this many beats in a row moves the clock there

    def __post_init__(self) -> None:
        if self.fps <= 0 or self.sample_rate <= 0 or self.sample_rate % self.fps:
            raise ValueError(f"sample_rate {self.sample_rate} must be a positive multiple of fps {self.fps}")
        if self.n_fft < self.hop:
            raise ValueError(f"n_fft {self.n_fft} is shorter than one hop ({self.hop} samples)")
        if not 0 < self.min_bpm < self.max_bpm:
            raise ValueError(f"need 0 < min_bpm < max_bpm, got {self.min_bpm}, {self.max_bpm}")
        if 60.0 * self.fps / self.min_bpm >= TEMPOGRAM_FRAMES:
            raise ValueError(f"min_bpm {self.min_bpm} needs a longer lag than the tempogram holds")
        if self.tempo_window_s <= 60.0 / self.min_bpm:
            raise ValueError(
                f"tempo_window_s {self.tempo_window_s} must hold a beat at min_bpm {self.min_bpm}"
            )

    @property
    def hop(self) -> int:
        """Audio samples per motion frame."""
        return self.sample_rate // self.fps


def load_audio(path: str | Path, sample_rate: int) -> np.ndarray:
    """Mono float32 samples of an audio file (wav, ogg, flac, mp3, ...) at sample_rate."""
    path = Path(path)
    if not path.is_file():
        raise AudioError(f"{path}: no such file")
    try:
        data, rate = sf.read(path, dtype="float32", always_2d=True)
        audio = data.mean(axis=1)
    except sf.LibsndfileError:
        # Formats libsndfile lacks (m4a, ...) go through librosa's audioread fallback.
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                audio, rate = librosa.load(path, sr=None, mono=True)
        except Exception as exc:  # audioread and its backends raise many unrelated types
            raise AudioError(f"{path}: cannot decode audio ({str(exc) or type(exc).__name__})") from exc
    if audio.size == 0:
        raise AudioError(f"{path}: no audio samples")
    broken = int(np.count_nonzero(~np.isfinite(audio)))
    if broken:
        raise AudioError(f"{path}: {broken} samples are not numbers (NaN or infinite): a corrupt file")
    if rate != sample_rate:
        audio = soxr.resample(audio, rate, sample_rate, quality="HQ")
    return np.ascontiguousarray(audio, dtype=np.float32)


def music_features(audio: np.ndarray, config: MusicConfig, n_frames: int | None = None) -> np.ndarray:
    """Features (T, 419) float32 of mono audio at config.sample_rate, one row per motion frame.

    T is ceil(len(audio) / hop) unless n_frames is given; the audio is zero-padded
    or cut to T frames first.
    """
    audio = np.asarray(audio, dtype=np.float32).reshape(-1)
    hop = config.hop
    if n_frames is None:
        n_frames = math.ceil(len(audio) / hop)
    if n_frames < 0:
        raise ValueError(f"n_frames must be >= 0, got {n_frames}")
    padded = np.zeros(n_frames * hop, dtype=np.float32)
    m = min(len(audio), len(padded))
    padded[:m] = audio[:m]
    stream = StreamingMusicFeatures(config)
    block = _OFFLINE_BLOCK_FRAMES * hop
    parts = [stream.push(padded[i : i + block]) for i in range(0, len(padded), block)]
    return np.concatenate(parts) if parts else np.zeros((0, MUSIC_DIM), np.float32)


@functools.lru_cache(maxsize=8)
def _bases(
    sample_rate: int, n_fft: int, n_mels: int, tempogram_window: str
) -> tuple[np.ndarray, scipy.sparse.csr_matrix, np.ndarray, np.ndarray]:
    """STFT window, mel and chroma filter banks (transposed) and tempogram window, built once."""
    # float64 throughout: a float32 basis against float64 spectra takes numpy's slow
    # mixed-type matmul path. The mel bank is sparse (each bin feeds at most two
    # bands), and a sparse product also keeps BLAS worker threads out of the unit:
    # on a busy laptop their wake-ups cost tens of ms for a 1 ms product.
    fft_window = librosa.filters.get_window("hann", n_fft, fftbins=True).astype(np.float64)
    mel = librosa.filters.mel(sr=sample_rate, n_fft=n_fft, n_mels=n_mels)
    chroma = librosa.filters.chroma(sr=sample_rate, n_fft=n_fft, tuning=0.0)
    tg_window = librosa.filters.get_window(tempogram_window, TEMPOGRAM_FRAMES, fftbins=True)
    return (
        fft_window,
        scipy.sparse.csr_matrix(mel.astype(np.float64)),  # (n_mels, n_fft/2+1)
        np.ascontiguousarray(chroma.T, dtype=np.float64),  # (n_fft/2+1, 12)
        np.asarray(tg_window, dtype=np.float64),
    )


class StreamingMusicFeatures:
    """Causal 419-d features from audio pushed in chunks of any size.

    State is bounded: under n_fft samples of audio, the last log-mel frame, the
    last 384 onset strengths and the beat tracker's phase.
    """

    def __init__(self, config: MusicConfig) -> None:
        self.config = config
        c = config
        self._fft_window, self._mel_basis, self._chroma_basis, self._tg_window = _bases(
            c.sample_rate, c.n_fft, c.n_mels, c.tempogram_window
        )
        self._beats = BeatTracker(c)
        self._peak_frames = max(1, round(c.peak_window_s * c.fps))
        self._wait_frames = round(c.peak_wait_s * c.fps)
        self.reset()

    def reset(self) -> None:
        """Forget all audio, as if the stream started now."""
        c = self.config
        self._audio = np.zeros(c.n_fft - c.hop)  # the zeros before the stream's first sample
        self._prev_logmel: np.ndarray | None = None
        self._onsets = np.zeros(TEMPOGRAM_FRAMES - 1)  # trailing onset strengths
        self._rooms = np.full(
            TEMPOGRAM_FRAMES - 1, -np.inf
        )  # the room's frame each was heard at (`heard_at`)
        self._frame = 0  # index of the next frame to emit
        self._last_peak = -(10**9)
        self._beats.reset()
        self.bad_samples = 0  # samples that were not finite or beyond MAX_SAMPLE, heard as silence

    @property
    def tempo_bpm(self) -> float:
        """The tempo the beat tracker follows now (BPM); NaN before the tempogram shows a pulse."""
        return self._beats.tempo_bpm

    @property
    def frames_out(self) -> int:
        """How many feature frames have been returned since the start or reset."""
        return self._frame

    def push(self, samples: np.ndarray) -> np.ndarray:
        """Add mono samples at config.sample_rate; return the (k, 419) frames now complete.

        Samples that are not finite, or beyond MAX_SAMPLE, are taken as silence (`bad_samples`
        counts them), so a broken input cannot stop the features or the beat."""
        c = self.config
        samples = np.asarray(samples, dtype=np.float64).reshape(-1)
        bad = ~np.isfinite(samples) | (np.abs(samples) > MAX_SAMPLE)
        if bad.any():  # a broken driver or cable: heard as silence, counted, never a crash
            self.bad_samples += int(bad.sum())
            samples = np.where(bad, 0.0, samples)
        buf = np.concatenate([self._audio, samples])
        k = (len(buf) - (c.n_fft - c.hop)) // c.hop
        if k <= 0:
            self._audio = buf
            return np.zeros((0, MUSIC_DIM), np.float32)
        frames = np.lib.stride_tricks.sliding_window_view(buf[: c.n_fft - c.hop + k * c.hop], c.n_fft)
        frames = frames[:: c.hop]  # (k, n_fft), frame i ends at the (i+1)-th new hop boundary
        self._audio = buf[k * c.hop :]
        power = np.abs(np.fft.rfft(frames * self._fft_window, axis=-1)) ** 2  # (k, n_fft/2+1)

        logmel = np.maximum(10.0 * np.log10(np.maximum((self._mel_basis @ power.T).T, 1e-10)), c.db_floor)
        mfcc = librosa.feature.mfcc(S=logmel.T, n_mfcc=N_MFCC).T  # (k, 20)
        chroma = librosa.util.normalize(power @ self._chroma_basis, norm=np.inf, axis=-1)  # (k, 12)
        prev = np.concatenate([logmel[:1] if self._prev_logmel is None else self._prev_logmel, logmel[:-1]])
        self._prev_logmel = logmel[-1:]
        onset = np.maximum(0.0, logmel - prev).mean(axis=-1)  # (k,)

        history = np.concatenate([self._onsets, onset])  # (383 + k,)
        self._onsets = history[k:]
        self._rooms = np.concatenate([self._rooms, np.full(k, -np.inf)])[k:]  # not known until told
        windows = np.lib.stride_tricks.sliding_window_view(history, TEMPOGRAM_FRAMES)  # (k, 384)
        tempogram = librosa.autocorrelate(windows * self._tg_window, axis=-1)
        tempogram = librosa.util.normalize(tempogram, norm=np.inf, axis=-1)  # (k, 384)

        tracked = self._beats.tempo_rows(windows)  # the tracker's own, weighing the newest onsets most
        peaks = np.zeros(k)
        beats = np.zeros(k)
        for i in range(k):
            peaks[i] = self._is_onset(windows[i])
            beats[i] = self._beats.step(tracked[i], windows[i])
            self._frame += 1

        out = np.concatenate(
            [mfcc, chroma, onset[:, None], peaks[:, None], tempogram, beats[:, None]], axis=-1
        )
        return out.astype(np.float32)

    @property
    def onset_rooms(self) -> np.ndarray:
        """The room's frame each trailing onset strength (oldest first) was heard at; -inf where not told."""
        return self._rooms.copy()

    def heard_at(self, rooms: np.ndarray) -> None:
        """The room's frames (k,) the newest k frames pushed were heard at, on a model clock
        (runtime/tempo.py): what `retime` reads them again by."""
        rooms = np.asarray(rooms, dtype=np.float64).reshape(-1)
        if len(rooms):
            self._rooms[-len(rooms) :] = rooms[-len(self._rooms) :]

    def retime(self, since: float, rate: float) -> None:
        """Hear again, as if heard at `rate`, the onsets heard since the room's frame `since`.

        The onsets (placed by `heard_at`) are read again, linearly between the room's frames they
        were heard at, on a grid of `rate` frames per room frame ending at the newest, so the
        tempogram made from them from now on shows the tempo the models hear on the clock now, not
        the burst they heard while it caught up (docs/design.md, Tempo). The frames already given
        are not touched."""
        keep = self._rooms < since
        if keep.all() or rate <= 0 or not np.isfinite(self._rooms[-1]):  # nothing since, or not told where
            return
        # every trailing strength on one model-time line: the kept ones a frame apart as they were
        # heard, those since `since` as far apart as `rate` puts their room frames, the two joined
        # where `since` falls between the frames (not a whole frame on: a slip of a frame at the
        # join is a phase jump the tempogram sees for the 12.8 s it holds it)
        told = np.isfinite(self._rooms)
        index = np.arange(len(self._rooms), dtype=np.float64)
        kept = keep & told
        if kept.sum() >= 2:
            ends = self._rooms[kept][[-2, -1]]
            at_since = index[kept][-1] + (since - ends[1]) / max(ends[1] - ends[0], 1e-9)
        else:
            at_since = index[~keep][0] - 1.0
        line = np.where(keep, index, at_since + (self._rooms - since) * rate)
        grid = line[-1] - np.arange(len(line) - 1, -1, -1, dtype=np.float64)
        onsets = np.interp(grid, line, self._onsets, left=0.0)
        rooms = np.full(len(grid), -np.inf)  # where each was heard: the line read back into the room
        later = grid >= at_since
        rooms[later] = since + (grid[later] - at_since) / rate
        if kept.any():
            earlier = ~later & (grid >= index[kept][0])
            rooms[earlier] = np.interp(grid[earlier], index[kept], self._rooms[kept])
        size = len(self._onsets)
        self._onsets, self._rooms = onsets[-size:], rooms[-size:]

    def _is_onset(self, window: np.ndarray) -> bool:
        """Causal peak pick on the trailing onset strengths `window` (384,), newest last."""
        x = window[-1]
        recent = window[-self._peak_frames - 1 : -1]
        scale = window.max()
        if scale <= 0 or x < recent.max() or x < recent.mean() + self.config.peak_delta * scale:
            return False
        if self._frame - self._last_peak <= self._wait_frames:
            return False
        self._last_peak = self._frame
        return True
