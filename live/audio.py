"""Audio in: a sound-card input or a music file, both through one ring-buffer callback.

The PortAudio callback only copies samples into a bounded ring buffer and notes
overflows (docs/design.md, "Live threads"); feature extraction happens on the engine
side, from `read_available()`. A music file is decoded up front (by the engine's
`load_audio`) and fed through the very same callback in real time, by a thread or,
when playing to the speakers, by the output stream's callback so what is heard and
what is analysed stay in step.

sounddevice is imported only when a device is needed: without PortAudio the import
raises OSError, and that must cost one line, not the session.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np

DEFAULT_CAPACITY_S = 10.0
FILE_BLOCK = 512  # samples per block when a file is fed in real time (~12 ms at 44.1 kHz)


class RingBuffer:
    """A bounded mono float32 buffer: writing past capacity drops the oldest samples, counted."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1 sample, got {capacity}")
        self._data = np.zeros(capacity, dtype=np.float32)
        self._end = 0  # total samples ever written; the write position is _end % capacity
        self._size = 0
        self._lock = threading.Lock()
        self.overflow_samples = 0  # samples dropped because the reader was too slow
        self.device_status = 0  # callbacks where PortAudio flagged an over/underflow
        self.last_status = ""

    @property
    def capacity(self) -> int:
        """Samples the buffer holds at most."""
        return len(self._data)

    def write(self, samples: np.ndarray) -> None:
        """Append samples (n,), dropping the oldest ones when full."""
        x = np.asarray(samples, dtype=np.float32).reshape(-1)
        cap = len(self._data)
        with self._lock:
            if len(x) > cap:
                self.overflow_samples += len(x) - cap
                self._end += len(x) - cap
                x = x[-cap:]
            n = len(x)
            self.overflow_samples += max(0, self._size + n - cap)
            self._size = min(cap, self._size + n)
            pos = self._end % cap
            first = min(n, cap - pos)
            self._data[pos : pos + first] = x[:first]
            self._data[: n - first] = x[first:]
            self._end += n

    def read_available(self) -> np.ndarray:
        """Take every buffered sample, oldest first, as (n,) float32."""
        with self._lock:
            cap, n = len(self._data), self._size
            start = (self._end - n) % cap
            out = np.concatenate([self._data[start : start + n], self._data[: max(0, start + n - cap)]])
            self._size = 0
            return out

    def note_status(self, status: object) -> None:
        """Record a PortAudio status flag (input overflow etc.) from the callback."""
        with self._lock:
            self.device_status += 1
            self.last_status = str(status)

    def __len__(self) -> int:
        with self._lock:
            return self._size


def make_callback(ring: RingBuffer) -> Callable:
    """The PortAudio-style input callback: copy channel 0 into the ring, note the status."""

    def callback(indata: np.ndarray, frames: int, time_info, status) -> None:
        ring.write(indata[:frames, 0])
        if status:
            ring.note_status(status)

    return callback


def load_sounddevice() -> tuple[ModuleType | None, str | None]:
    """The sounddevice module, or None and the reason (no PortAudio, not installed)."""
    try:
        import sounddevice
    except OSError as exc:
        return None, f"PortAudio library not found ({exc})"
    except ImportError:
        return None, "the sounddevice package is not installed"
    return sounddevice, None


class AudioInput:
    """A sound-card input stream feeding a ring buffer."""

    def __init__(
        self,
        sd: ModuleType,
        device: int | str | None,
        sample_rate: int,
        *,
        capacity_s: float = DEFAULT_CAPACITY_S,
        blocksize: int = 0,
    ) -> None:
        self.sample_rate = int(sample_rate)
        self.ring = RingBuffer(int(capacity_s * sample_rate))
        self._stream = sd.InputStream(
            device=device,
            channels=1,
            samplerate=sample_rate,
            dtype="float32",
            blocksize=blocksize,
            callback=make_callback(self.ring),
        )
        self.description = f"audio input {device if device is not None else 'default'} at {sample_rate} Hz"

    def start(self) -> AudioInput:
        """Start capturing (the device is released again if it will not start)."""
        try:
            self._stream.start()
        except BaseException:
            self._stream.close()
            raise
        return self

    def read_available(self) -> np.ndarray:
        """Samples captured since the last call, (n,) float32."""
        return self.ring.read_available()

    def close(self) -> None:
        """Stop capturing and release the device."""
        self._stream.stop()
        self._stream.close()


class FileAudioSource:
    """A decoded audio file fed through the input callback in real time (optionally also played)."""

    def __init__(
        self,
        path: str | Path,
        sample_rate: int,
        *,
        play: bool = False,
        loop: bool = False,
        capacity_s: float = DEFAULT_CAPACITY_S,
        block: int = FILE_BLOCK,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        from dany.engine.music.features import load_audio  # librosa: only when a file is played

        self.samples, self.sample_rate = load_audio(path, int(sample_rate)), int(sample_rate)
        self.ring = RingBuffer(int(capacity_s * self.sample_rate))
        self.loop = loop
        self.block = block
        self.play = play
        self.playing = False  # True once the speakers are actually being fed
        self.note: str | None = None  # one line on what went wrong with playback, if anything
        self.description = f"music {Path(path).name} at {self.sample_rate} Hz"
        self._callback = make_callback(self.ring)
        self._clock = clock
        self._pos = 0
        self._pos_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._out = None

    @property
    def finished(self) -> bool:
        """True once the whole file has been fed (never with loop)."""
        return not self.loop and self._pos >= len(self.samples)

    def next_block(self, n: int) -> np.ndarray:
        """The next n samples of the file (zeros past its end unless looping), (n,) float32."""
        with self._pos_lock:
            out = np.zeros(n, dtype=np.float32)
            filled = 0
            while filled < n and (self.loop or self._pos < len(self.samples)):
                if self._pos >= len(self.samples):
                    self._pos = 0
                take = min(n - filled, len(self.samples) - self._pos)
                out[filled : filled + take] = self.samples[self._pos : self._pos + take]
                self._pos += take
                filled += take
            return out

    def feed(self, n: int) -> np.ndarray:
        """Push the next n samples through the input callback; returns them."""
        block = self.next_block(n)
        self._callback(block[:, None], n, None, None)
        return block

    def start(self) -> FileAudioSource:
        """Start feeding (and playing, when asked and a device opens)."""
        if self.play and self._open_output():
            return self
        self._thread = threading.Thread(target=self._run, name="music-file", daemon=True)
        self._thread.start()
        return self

    def _open_output(self) -> bool:
        sd, reason = load_sounddevice()
        if sd is None:
            self.note = f"cannot play music to the speakers: {reason}"
            return False

        def out_callback(outdata: np.ndarray, frames: int, time_info, status) -> None:
            block = self.feed(frames)
            outdata[:, 0] = block
            if status:
                self.ring.note_status(status)

        try:
            self._out = sd.OutputStream(
                samplerate=self.sample_rate, channels=1, dtype="float32", callback=out_callback
            )
            self._out.start()
        except (sd.PortAudioError, OSError, ValueError) as exc:
            self._out = None
            self.note = f"cannot play music to the speakers ({exc})"
            return False
        self.playing = True
        return True

    def _run(self) -> None:
        # A block is delivered once it has "been recorded", as a sound card would deliver it.
        start, sent = self._clock(), 0
        while not self._stop.is_set() and not self.finished:
            due = start + (sent + self.block) / self.sample_rate
            if self._stop.wait(max(0.0, due - self._clock())):
                return
            self.feed(self.block)
            sent += self.block

    def read_available(self) -> np.ndarray:
        """Samples fed since the last call, (n,) float32."""
        return self.ring.read_available()

    def close(self) -> None:
        """Stop feeding and playing."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._out is not None:
            self._out.stop()
            self._out.close()
            self._out = None


AudioSource = AudioInput | FileAudioSource


def _device_arg(device: str | None) -> int | str | None:
    if device is None or device.strip().lower() in ("", "default"):
        return None
    return int(device) if device.strip().isdigit() else device


def playback_note(source: FileAudioSource) -> str | None:
    """One line on a started music file whose playback failed (it is fed on silently); None when fine."""
    return None if source.note is None else f"audio: {source.note}; feeding the music silently"


def open_audio(
    device: str | None,
    music_file: Path | None,
    sample_rate: int,
    *,
    play: bool = False,
    capacity_s: float = DEFAULT_CAPACITY_S,
    start_file: bool = True,
) -> tuple[AudioSource | None, str | None]:
    """Open and start the audio source: (source, None), or (None, one line on why there is none).

    `start_file` False: a music file is opened (read, checked) but not started; its `start()`
    begins the feeding (and playing), and its `note` then says what went wrong with playback.

    `music_file` wins over `device`; device 'none' means lead-only. A file that cannot be
    read is the user's mistake and raises AudioError; a missing sound card or PortAudio
    is not, and yields None so the caller runs lead-only. With a file, playback trouble
    leaves the source running silently and comes back as the note.
    """
    if music_file is not None:
        source = FileAudioSource(music_file, sample_rate, play=play, capacity_s=capacity_s)
        if start_file:
            source.start()
        return source, playback_note(source)
    if device is not None and device.strip().lower() == "none":
        return None, "audio: none; lead-only guidance"
    sd, reason = load_sounddevice()
    if sd is None:
        return None, f"audio: {reason}; running lead-only"
    try:
        source_in = AudioInput(sd, _device_arg(device), sample_rate, capacity_s=capacity_s).start()
    except (sd.PortAudioError, OSError, ValueError) as exc:
        name = device or "default input"
        return None, f"audio: cannot open {name} ({exc}); running lead-only"
    return source_in, None
