"""Audio in: the ring buffer, a music file through the callback path, missing devices."""

from __future__ import annotations

import sys
import time
import types

import numpy as np
import pytest
import soundfile

from dany.engine.errors import AudioError
from dany.live import audio
from dany.live.audio import FileAudioSource, RingBuffer, make_callback, open_audio

SR = 8000


def test_ring_buffer_keeps_order_and_drains():
    ring = RingBuffer(10)
    ring.write(np.arange(4))
    ring.write(np.arange(4, 7))
    np.testing.assert_array_equal(ring.read_available(), np.arange(7))
    assert len(ring) == 0 and ring.read_available().shape == (0,)
    ring.write(np.arange(7, 15))  # wraps around the end of the storage
    np.testing.assert_array_equal(ring.read_available(), np.arange(7, 15))
    assert ring.overflow_samples == 0


def test_ring_buffer_overflow_drops_oldest_and_counts():
    ring = RingBuffer(10)
    ring.write(np.arange(8))
    ring.write(np.arange(8, 14))
    np.testing.assert_array_equal(ring.read_available(), np.arange(4, 14))
    assert ring.overflow_samples == 4
    ring.write(np.arange(100, 125))  # one block larger than the whole buffer
    np.testing.assert_array_equal(ring.read_available(), np.arange(115, 125))
    assert ring.overflow_samples == 4 + 15


def test_callback_copies_channel_zero_and_notes_status():
    ring = RingBuffer(100)
    cb = make_callback(ring)
    block = np.stack([np.arange(16, dtype=np.float32), -np.ones(16, np.float32)], axis=1)
    cb(block, 16, None, None)
    cb(block, 16, None, "input overflow")
    np.testing.assert_array_equal(ring.read_available(), np.tile(np.arange(16), 2))
    assert ring.device_status == 1 and ring.last_status == "input overflow"


@pytest.fixture
def click_file(tmp_path):
    """0.25 s at 8 kHz, stereo, with a click every 1000 samples."""
    x = np.zeros((SR // 4, 2), dtype=np.float32)
    x[::1000] = 0.8
    path = tmp_path / "clicks.wav"
    soundfile.write(path, x, SR)
    return path


def test_file_source_feeds_the_callback_path(click_file):
    src = FileAudioSource(click_file, SR)
    blocks = [src.feed(512) for _ in range(4)]  # 2048 samples, the file has 2000
    got = src.read_available()
    assert got.shape == (2048,)
    np.testing.assert_array_equal(np.concatenate(blocks), got)
    assert np.flatnonzero(got > 0.5).tolist() == [0, 1000]
    assert np.all(got[2000:] == 0) and src.finished


def test_file_source_in_real_time_on_a_thread(click_file):
    src = FileAudioSource(click_file, SR, block=250).start()
    deadline = time.monotonic() + 3.0
    while not src.finished and time.monotonic() < deadline:
        time.sleep(0.02)
    src.close()
    got = src.read_available()
    assert len(got) == 2000
    assert np.flatnonzero(got > 0.5).tolist() == [0, 1000]


def test_file_source_resamples_and_loops(click_file):
    src = FileAudioSource(click_file, 16000, loop=True)
    assert src.sample_rate == 16000 and len(src.samples) == 4000
    src.feed(6000)
    assert not src.finished and len(src.read_available()) == 6000


def test_missing_music_file_is_an_audio_error(tmp_path):
    with pytest.raises(AudioError, match="no such file"):
        open_audio(None, tmp_path / "nope.wav", SR)
    bad = tmp_path / "bad.wav"
    bad.write_bytes(b"not audio at all")
    with pytest.raises(AudioError, match="bad.wav: cannot decode audio"):
        open_audio(None, bad, SR)


def test_audio_none_means_lead_only():
    source, note = open_audio("none", None, SR)
    assert source is None and "lead-only" in note


def test_missing_portaudio_gives_one_line(monkeypatch):
    monkeypatch.setattr(audio, "load_sounddevice", lambda: (None, "PortAudio library not found (x)"))
    source, note = open_audio(None, None, SR)
    assert source is None
    assert note == "audio: PortAudio library not found (x); running lead-only"
    assert "\n" not in note


def test_import_oserror_is_caught(monkeypatch):
    class Finder:
        def find_spec(self, name, path=None, target=None):
            if name == "sounddevice":
                raise OSError("PortAudio library not found")
            return None

    monkeypatch.delitem(sys.modules, "sounddevice", raising=False)
    monkeypatch.setattr(sys, "meta_path", [Finder(), *sys.meta_path])
    sd, reason = audio.load_sounddevice()
    assert sd is None and "PortAudio" in reason


def _fake_sounddevice(error: str) -> types.ModuleType:
    fake = types.ModuleType("sounddevice")

    class PortAudioError(Exception):
        pass

    def stream(**kwargs):
        raise PortAudioError(error)

    fake.PortAudioError = PortAudioError
    fake.InputStream = stream
    fake.OutputStream = stream
    return fake


def test_missing_sound_card_gives_one_line(monkeypatch):
    fake = _fake_sounddevice("Error querying device -1")
    monkeypatch.setattr(audio, "load_sounddevice", lambda: (fake, None))
    source, note = open_audio(None, None, SR)
    assert source is None
    assert note == "audio: cannot open default input (Error querying device -1); running lead-only"


def test_music_without_speakers_still_feeds_the_engine(monkeypatch, click_file):
    fake = _fake_sounddevice("no output device")
    monkeypatch.setattr(audio, "load_sounddevice", lambda: (fake, None))
    source, note = open_audio(None, click_file, SR, play=True)
    try:
        assert source is not None and not source.playing
        assert "cannot play music" in note and "no output device" in note
    finally:
        source.close()


def test_audio_input_with_a_fake_stream(monkeypatch):
    """The input stream is opened mono float32 with the ring callback, and feeds read_available."""
    opened = {}

    class Stream:
        def __init__(self, **kwargs):
            opened.update(kwargs)

        def start(self):
            opened["callback"](np.ones((32, 1), np.float32), 32, None, None)

        def stop(self):
            pass

        def close(self):
            pass

    fake = _fake_sounddevice("unused")
    fake.InputStream = Stream
    monkeypatch.setattr(audio, "load_sounddevice", lambda: (fake, None))
    source, note = open_audio("2", None, SR)
    assert note is None and opened["device"] == 2 and opened["channels"] == 1
    assert source.read_available().tolist() == [1.0] * 32
    source.close()


def test_a_music_file_opened_for_a_show_waits_to_be_started(click_file):
    """`dany live --music FILE` opens the file before the engine warms up and starts it once the
    partner can dance, so the track plays from its beginning (it used to lose the warm-up's seconds)."""
    source, note = open_audio(None, click_file, SR, start_file=False)
    try:
        time.sleep(0.2)
        assert note is None and len(source.read_available()) == 0 and not source.finished
        source.start()
        deadline = time.monotonic() + 3.0
        while not source.finished and time.monotonic() < deadline:
            time.sleep(0.02)
        got = source.read_available()
        assert np.flatnonzero(got > 0.5).tolist() == [0, 1000]  # from its first sample
    finally:
        source.close()
