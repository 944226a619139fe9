"""Recording a live session into the .npz motion contract: appended in small chunks, joined at the end.

The engine thread hands over one `UnitResult` per unit (lead at the model rate, the
partner computed for it, aligned, lead times, compute latency, mode); `add` only queues
it. Every `interval_s` (2 s, the first flush within 2 s of the first unit) the background
thread writes the units since the last flush as one small chunk, `FILE.npz.chunks/
chunk_000001.npz`, ..., each through a temporary name, fsync and an atomic rename, and
forgets them: a flush costs the same after an hour as after a minute, memory stays flat,
and a hard kill (SIGKILL, power) loses at most the last interval. On a clean end
(`close`: Ctrl-C, SIGTERM, --duration, an error) the chunks are joined, streamed member by
member without loading the session into memory, into FILE.npz (temporary file, atomic
rename) and the chunk folder is removed.

A chunk folder left by an interrupted session (the process was killed) is recovered when
a recorder for the same path starts: joined into `FILE.recovered-<start time>.npz` beside
it (never over a finished recording), or removed when it holds nothing, and `recovered`
says so in one line (`dany live` prints it). `recover(path)` does the same on its own.

Arrays beside the contract's lead/partner/aligned/fps/joint_names:
  time (T,) lead time of each frame on the sender's clock; frame (T,) model-frame index;
  held (T,) the lead had stopped (or rested) and its last pose was held;
  unit_index, unit_compute_ms, unit_mode (str), unit_steps, unit_guidance (str: one-pass,
  variants, none; empty for a unit not computed), unit_lam, unit_aligned, unit_dropped_inputs
  (U,); unit_arrival_s, unit_ready_s, unit_due_s (U,) the live timing on the monotonic clock: the lead data completing the unit arrived, the unit was ready,
  its first frame was due (latency of that frame = due - arrival + the unit's span);
  notices (N,) str; stats_json () str, input counters; flush_ms (C,) what each chunk's
  write cost; recording_id () str, the session's id (also in the chunk folder's meta.json).
`music` (T, 419) is written when every unit had music features. A troupe adds troupe
(T, P-1, 24, 3), troupe_aligned (T, P-1) and unit_troupe_lam (U, P-1): its partners after
the first (partner 0 is `partner`).
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import threading
import time
import uuid
import zipfile
from pathlib import Path

import numpy as np

from dany.engine.motion.skeleton import JOINT_NAMES
from dany.engine.runtime.unit import UnitResult

CHUNKS_SUFFIX = ".chunks"  # FILE.npz -> FILE.npz.chunks/
META = "meta.json"
_SCALARS = ("stats_json",)  # per chunk, the last one wins
_FIRST = ("lead", "partner", "aligned", "music", "troupe", "fps", "joint_names")  # the contract's keys first


def chunk_dir(path: str | Path) -> Path:
    """The folder a recording to `path` appends its chunks to."""
    path = Path(path)
    return path.with_name(path.name + CHUNKS_SUFFIX)


class Recorder:
    """Queues units and appends them to `path`'s chunk folder; safe to call from several threads."""

    def __init__(
        self,
        path: str | Path,
        fps: float,
        *,
        name: str = "live",
        interval_s: float | None = 2.0,
        clock=time.monotonic,
    ):
        self.path = Path(path)
        self.fps = float(fps)
        self.name = name
        self.interval_s = interval_s
        self.chunks = chunk_dir(self.path)
        self.id = uuid.uuid4().hex
        self._clock = clock
        # One line about a leftover of an interrupted session (recovered or removed), else None.
        self.recovered: str | None = recover(self.path)
        self._pending: list[UnitResult] = []
        self._pending_since: float | None = None  # clock() when the oldest pending unit came
        self._notices: list[str] = []
        self._stats: dict = {}
        self._stats_dirty = False
        self._units = 0
        self._chunk_count = 0
        self._lock = threading.Lock()  # guards the fields above
        self._write_lock = threading.Lock()  # one writer at a time
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self.flush_seconds: list[float] = []  # wall time of each chunk written (for soak figures)

    @property
    def units(self) -> int:
        """Units recorded so far (written or pending)."""
        with self._lock:
            return self._units

    def add(self, unit: UnitResult) -> None:
        """Record one unit (cheap: no copy, no I/O)."""
        with self._lock:
            self._pending.append(unit)
            self._units += 1
            if self._pending_since is None:
                self._pending_since = self._clock()

    def note(self, text: str) -> None:
        """Record a notice (lead stopped, sender changed, unit error ...)."""
        with self._lock:
            self._notices.append(text)
            if self._pending_since is None:
                self._pending_since = self._clock()

    def set_stats(self, stats: dict) -> None:
        """Replace the input counters written with the next flush (a JSON-able dict)."""
        with self._lock:
            if stats != self._stats:
                self._stats, self._stats_dirty = dict(stats), True

    def flush(self) -> bool:
        """Append what came since the last flush as one chunk; False when there is nothing new."""
        with self._write_lock:
            with self._lock:
                if not self._pending and not self._notices and not self._stats_dirty:
                    return False
                units, notices, stats = self._pending, self._notices, dict(self._stats)
                self._pending, self._notices, self._stats_dirty = [], [], False
                since, self._pending_since = self._pending_since, None
            started = time.perf_counter()
            try:
                self._write_chunk(units, notices, stats)
            except BaseException:
                with self._lock:  # try again at the next flush, in order
                    self._pending = units + self._pending
                    self._notices = notices + self._notices
                    self._stats_dirty = True
                    self._pending_since = since if since is not None else self._clock()
                raise
            self.flush_seconds.append(time.perf_counter() - started)
            return True

    def _write_chunk(self, units: list[UnitResult], notices: list[str], stats: dict) -> None:
        if not self.chunks.exists():
            self.chunks.mkdir(parents=True)
            meta = {"id": self.id, "name": self.name, "fps": self.fps, "started": time.time()}
            _write_atomic(self.chunks / META, json.dumps(meta).encode())
        arrays = _arrays(units, notices, stats)
        final = self.chunks / f"chunk_{self._chunk_count + 1:06d}.npz"
        tmp = final.with_name(final.name + ".part")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)  # uncompressed: a flush is a copy, not a compression
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
        self._chunk_count += 1

    def start(self) -> Recorder:
        """Start flushing in the background (no-op without an interval)."""
        if self.interval_s and self._thread is None:
            self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
            self._thread.start()
        return self

    def close(self) -> bool:
        """Stop flushing, write the last chunk and join all chunks into `path`; True when written."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._closed:
            return False
        self.flush()
        self._closed = True
        if not self.chunks.exists():
            return False
        flush_ms = np.asarray(self.flush_seconds, dtype=np.float64) * 1000.0
        written = join_chunks(self.chunks, self.path, recording_id=self.id, extra={"flush_ms": flush_ms})
        shutil.rmtree(self.chunks, ignore_errors=True)
        return written

    def _run(self) -> None:
        tick = min(0.2, float(self.interval_s))
        while not self._stop.wait(tick):
            with self._lock:
                since = self._pending_since
            if since is None or self._clock() - since < self.interval_s:
                continue
            try:
                self.flush()
            except OSError:  # a full disk now must not end the session; the final flush reports it
                continue


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _arrays(units: list[UnitResult], notices: list[str], stats: dict) -> dict[str, np.ndarray]:
    """One chunk's arrays: per-frame and per-unit arrays of `units`, the notices, the stats."""
    n_joints = len(JOINT_NAMES)

    def frames(key: str, dtype, shape=()) -> np.ndarray:
        parts = [np.asarray(getattr(u, key)) for u in units]
        return np.concatenate(parts).astype(dtype) if parts else np.zeros((0, *shape), dtype)

    def per_unit(values: list, dtype) -> np.ndarray:
        return np.array(values, dtype=dtype) if values else np.zeros(0, dtype)

    arrays = {
        "lead": frames("lead", np.float32, (n_joints, 3)),
        "partner": frames("partner", np.float32, (n_joints, 3)),
        "aligned": per_unit([u.aligned for u in units for _ in range(len(u.frames))], bool),
        "time": frames("times", np.float64),
        "frame": frames("frames", np.int64),
        "held": frames("held", bool),
        "unit_index": per_unit([u.index for u in units], np.int64),
        "unit_compute_ms": per_unit([u.compute_ms for u in units], np.float64),
        "unit_mode": per_unit([u.mode for u in units], str),
        "unit_steps": per_unit([u.steps for u in units], np.int64),
        "unit_guidance": per_unit([u.guidance for u in units], str),
        "unit_lam": per_unit([u.lam for u in units], np.float64),
        "unit_aligned": per_unit([u.aligned for u in units], bool),
        "unit_dropped_inputs": per_unit([u.dropped_inputs for u in units], np.int64),
        "unit_arrival_s": per_unit([u.arrival for u in units], np.float64),
        "unit_ready_s": per_unit([u.ready for u in units], np.float64),
        "unit_due_s": per_unit([u.due for u in units], np.float64),
        "notices": per_unit(notices, str),
        "stats_json": np.asarray(json.dumps(stats, sort_keys=True)),
    }
    if units and all(u.music is not None for u in units):
        arrays["music"] = frames("music", np.float32, (0,))
    if units and units[0].troupe:  # a troupe: its partners after the first, frame-major
        arrays["troupe"] = np.concatenate([np.stack([m.partner for m in u.troupe], axis=1) for u in units])
        arrays["troupe_aligned"] = np.concatenate(
            [np.repeat([[m.aligned for m in u.troupe]], len(u.frames), axis=0) for u in units]
        )
        arrays["unit_troupe_lam"] = np.array([[m.lam for m in u.troupe] for u in units], dtype=np.float64)
    return arrays


# ---- joining ---------------------------------------------------------------------------------


def _headers(chunk: Path) -> dict[str, tuple]:
    """key -> (shape, fortran_order, dtype, data offset or None) of each member, from the headers only.

    The offset is where a stored (uncompressed) member's array data starts in the file,
    so the join copies it with plain reads instead of reopening the zip for every key.
    """
    out = {}
    with zipfile.ZipFile(chunk) as z, open(chunk, "rb") as raw:
        for info in z.infolist():
            if not info.filename.endswith(".npy"):
                continue
            with z.open(info) as f:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    header = np.lib.format.read_array_header_1_0(f)
                else:
                    header = np.lib.format.read_array_header_2_0(f)
                npy_header = f.tell()
            offset = None
            if info.compress_type == zipfile.ZIP_STORED:
                raw.seek(info.header_offset + 26)  # the local header's name and extra lengths
                name_len, extra_len = struct.unpack("<HH", raw.read(4))
                offset = info.header_offset + 30 + name_len + extra_len + npy_header
            out[info.filename[:-4]] = (*header, offset)
    return out


def _chunk_files(folder: Path) -> list[Path]:
    return sorted(folder.glob("chunk_*.npz"))


def join_chunks(
    folder: Path, path: Path, *, recording_id: str | None = None, extra: dict[str, np.ndarray] | None = None
) -> bool:
    """Join a chunk folder into one .npz at `path` (temporary file, atomic rename); False when empty.

    The big per-frame members are streamed chunk by chunk (raw bytes, no decoding), so
    joining an hour holds one chunk's member in memory, not the session.
    """
    meta = _read_meta(folder)
    readable: list[tuple[Path, dict]] = []
    for chunk in _chunk_files(folder):
        try:
            readable.append((chunk, _headers(chunk)))
        except (OSError, ValueError, zipfile.BadZipFile):
            continue  # a damaged chunk (disk trouble): join the others
    total_frames = sum(h["lead"][0][0] for _, h in readable if "lead" in h)
    if not readable or total_frames == 0:
        return False
    keys: list[str] = []
    for _, headers in readable:
        keys += [k for k in headers if k not in keys]
    # music only when every chunk with frames has it (else no music rather than a wrong one)
    with_frames = [h for _, h in readable if h.get("lead", ((0,),))[0][0] > 0]
    if not all("music" in h for h in with_frames):
        keys = [k for k in keys if k != "music"]
    keys = [k for k in _FIRST if k in keys] + [k for k in keys if k not in _FIRST]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    fps = float(meta.get("fps", 30.0))
    rid = recording_id or str(meta.get("id", ""))
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as out:
        for key in keys:
            parts = [(c, h[key]) for c, h in readable if key in h]
            if key == "music":
                parts = [(c, h[key]) for c, h in readable if h["lead"][0][0] > 0]
            if key in _SCALARS:
                _write_member(out, key, _load_member(parts[-1][0], key))
            else:
                _write_concatenated(out, key, parts)
        _write_member(out, "fps", np.asarray(fps, dtype=np.float64))
        _write_member(out, "joint_names", np.asarray(JOINT_NAMES))
        _write_member(out, "recording_id", np.asarray(rid))
        for key, value in (extra or {}).items():
            _write_member(out, key, value)
    with open(tmp, "rb+") as f:  # the zip is complete once closed: on disk before the rename
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return True


def _load_member(chunk: Path, key: str) -> np.ndarray:
    with np.load(chunk, allow_pickle=False) as f:
        return f[key]


def _write_member(out: zipfile.ZipFile, key: str, array: np.ndarray) -> None:
    with out.open(key + ".npy", "w", force_zip64=True) as f:
        np.lib.format.write_array(f, np.asanyarray(array), allow_pickle=False)


def _write_concatenated(out: zipfile.ZipFile, key: str, parts: list[tuple[Path, tuple]]) -> None:
    """Member `key` as the concatenation (axis 0) of the chunks' members."""
    dtypes = {np.dtype(h[2]) for _, h in parts}
    tails = {tuple(h[0][1:]) for _, h in parts}
    if len(dtypes) != 1 or len(tails) != 1 or any(h[1] for _, h in parts) or dtypes.pop().hasobject:
        # differing string widths or shapes: small members, concatenated in memory
        arrays = [_load_member(c, key) for c, _ in parts]
        _write_member(out, key, np.concatenate(arrays) if arrays else np.zeros(0))
        return
    shape0, _, dtype, _ = parts[0][1]
    total = sum(h[0][0] for _, h in parts)
    header = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False}
    header["shape"] = (total, *shape0[1:])
    with out.open(key + ".npy", "w", force_zip64=True) as f:
        np.lib.format.write_array_header_2_0(f, header)
        for chunk, (shape, _, _, offset) in parts:
            nbytes = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
            if offset is not None:
                with open(chunk, "rb") as src:
                    src.seek(offset)
                    f.write(src.read(nbytes))
            else:
                f.write(np.ascontiguousarray(_load_member(chunk, key)).tobytes())


def _read_meta(folder: Path) -> dict:
    try:
        return json.loads((folder / META).read_text())
    except (OSError, ValueError):
        return {}


def _recovered_name(path: Path, started: float | None) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(started)) if started else "unknown"
    candidate = path.with_name(f"{path.stem}.recovered-{stamp}{path.suffix}")
    n = 2
    while candidate.exists():
        candidate = path.with_name(f"{path.stem}.recovered-{stamp}-{n}{path.suffix}")
        n += 1
    return candidate


def _recorded_id(path: Path) -> str | None:
    try:
        with np.load(path, allow_pickle=False) as f:
            return str(f["recording_id"]) if "recording_id" in f.files else None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError):
        return None


def recover(path: str | Path) -> str | None:
    """Recover what an interrupted recording to `path` left; one line on what was done, else None.

    A chunk folder becomes `<stem>.recovered-<start time>.npz` beside `path` (or is removed
    when it holds no frames, or when `path` already holds its recording); temporary files of
    an interrupted write are removed.
    """
    path = Path(path)
    folder = chunk_dir(path)
    said: list[str] = []
    for tmp in (path.with_name(path.name + ".part"), path.with_name(path.name + ".part.npz")):
        if tmp.exists():
            tmp.unlink()
            said.append(f"removed {tmp.name}, a file left half-written")
    if folder.is_dir():
        meta = _read_meta(folder)
        chunks = _chunk_files(folder)
        if meta.get("id") and path.exists() and _recorded_id(path) == meta["id"]:
            shutil.rmtree(folder)  # killed after joining, before cleaning up: nothing lost
        elif not chunks:
            shutil.rmtree(folder)
            said.append(f"removed {folder.name}, an empty leftover of an interrupted recording")
        else:
            target = _recovered_name(path, meta.get("started"))
            try:
                written = join_chunks(folder, target)
            except (OSError, ValueError, zipfile.BadZipFile) as exc:
                return f"could not recover the interrupted recording in {folder}: {exc} (left as it is)"
            if written:
                with np.load(target, allow_pickle=False) as f:
                    frames, units = len(f["lead"]), len(f["unit_index"])
                fps = float(meta.get("fps", 30.0))
                said.append(
                    f"recovered an interrupted recording ({units} units, {frames / fps:.0f} s) into {target}"
                )
            else:
                said.append(f"removed {folder.name}, an empty leftover of an interrupted recording")
            shutil.rmtree(folder)
    return "; ".join(said) if said else None
