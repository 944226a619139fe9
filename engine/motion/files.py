"""Motion files in and out: BVH, the project's .npz contract and AIST-M Lead-Partner files.

Every reader returns a `Take`: joint positions (T,24,3) in metres, y up, SMPL-24 order,
resampled to the requested frame rate.
"""

from __future__ import annotations

import json
import pickle
import re
import warnings
import zipfile
import zlib
from fractions import Fraction
from pathlib import Path

import numpy as np
from scipy.signal import resample_poly

from dany.engine.errors import MotionFormatError
from dany.engine.motion.bvh import bvh_units, load_joint_map, match_bvh, parse_bvh, to_smpl
from dany.engine.motion.skeleton import JOINT_NAMES, NUM_JOINTS
from dany.engine.motion.take import Take
from dany.engine.music.layout import MUSIC_DIM

STATURE_M = 1.70  # body height the BVH units are rescaled to when the file is not in metres
STATURE_RANGE_M = (1.0, 2.5)  # a lead's median joint height outside this is in other units
PAIR_SLACK_FRAMES = 5  # a BVH pair differing by more is cut to the shorter with a warning
AIST_FPS = 60.0
# What np.load raises on a corrupt or truncated file (a broken .npz is a broken zip).
_LOAD_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error)


def resample(x: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """Resample a time series (T, ...) from src_fps to dst_fps with an anti-aliasing filter.

    Polyphase filtering (not frame dropping), with edges padded linearly so the
    first and last frames stay put. Output length is ceil(T * dst / src).
    """
    if abs(src_fps - dst_fps) < 1e-9 or len(x) == 0:
        return x.copy()
    ratio = Fraction(dst_fps / src_fps).limit_denominator(1000)
    if len(x) < 2:
        return np.repeat(x, int(np.ceil(ratio)), axis=0)
    out = resample_poly(x.astype(np.float64), ratio.numerator, ratio.denominator, axis=0, padtype="line")
    return out.astype(x.dtype, copy=False)


def _check_joints(arr: object, source: str, what: str) -> np.ndarray:
    a = np.asarray(arr, dtype=np.float32)
    if a.ndim == 2 and a.shape[1] == NUM_JOINTS * 3:
        a = a.reshape(len(a), NUM_JOINTS, 3)
    if a.ndim != 3 or a.shape[1:] != (NUM_JOINTS, 3):
        raise MotionFormatError(f"{source}: {what} has shape {a.shape}, expected (T, 24, 3)")
    if len(a) == 0:
        raise MotionFormatError(f"{source}: {what} has no frames")
    if not np.isfinite(a).any():
        raise MotionFormatError(f"{source}: {what} has no finite joints (all NaN or Inf)")
    if not np.isfinite(a).all():
        bad = int(np.argwhere(~np.isfinite(a).all(axis=(1, 2)))[0, 0])
        raise MotionFormatError(f"{source}: {what} holds NaN or Inf (first at frame {bad})")
    return a


def read_bvh(
    path: str | Path,
    fps: float | None = None,
    joint_map: str | Path | None = None,
    scale: float | None = None,
) -> tuple[np.ndarray, float]:
    """SMPL-24 joints (T,24,3) in metres and the frame rate from a BVH file.

    Common rigs (CMU, Mixamo, Unity, LAFAN1, Rokoko, ..., dany's own; engine/motion/rigs.py)
    are recognised by their joint names; another skeleton needs a joint map file. `scale`
    converts file units to metres; by default the unit is told from the rest pose's
    stature (metres, centimetres, inches), else the stature is mapped to STATURE_M
    (with a warning, but for CMU's files).
    """
    bvh = parse_bvh(path)
    naming = None
    if joint_map:
        mapping = load_joint_map(joint_map)
    else:
        match = match_bvh(bvh, str(path))
        mapping, naming = match.joint_map, match.naming
    joints = to_smpl(bvh, mapping, str(path))
    if scale is None:
        units = bvh_units(bvh, STATURE_M, naming, str(path))
        if units.notice:
            warnings.warn(units.notice, stacklevel=2)
        scale = units.scale
    joints = (joints * scale).astype(np.float32)
    joints = _check_joints(joints, str(path), "motion")
    if fps is not None:
        joints = resample(joints, bvh.fps, fps)
    return joints, fps or bvh.fps


def bvh_scale(path: str | Path, joint_map: str | Path | None = None) -> float:
    """The factor read_bvh applies by default (file units to metres), by the same unit rule."""
    bvh = parse_bvh(path)
    naming = None if joint_map else match_bvh(bvh, str(path)).naming
    units = bvh_units(bvh, STATURE_M, naming, str(path))
    if units.notice:
        warnings.warn(units.notice, stacklevel=2)
    return units.scale


def save_take(path: str | Path, take: Take, **extra: np.ndarray) -> None:
    """Write a take in the .npz contract (lead, partner, aligned, fps, joint_names, + extra)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {
        "lead": take.lead.astype(np.float32),
        "fps": np.asarray(take.fps, dtype=np.float64),
        "joint_names": np.asarray(JOINT_NAMES),
    }
    if take.partner is not None:
        arrays["partner"] = take.partner.astype(np.float32)
    if take.aligned is not None:
        arrays["aligned"] = take.aligned.astype(bool)
    if take.music is not None:
        arrays["music"] = take.music.astype(np.float32)
    if take.troupe is not None:
        arrays["troupe"] = take.troupe.astype(np.float32)
        if take.troupe_aligned is not None:
            arrays["troupe_aligned"] = take.troupe_aligned.astype(bool)
    arrays.update(extra)
    tmp = path.with_name(path.name + ".part.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)


def read_npz(path: str | Path, fps: float | None = None) -> Take:
    """Read the project's .npz motion file (pickles refused)."""
    path = Path(path)
    if not path.is_file():
        raise MotionFormatError(f"{path}: no such file")
    with open(path, "rb") as f:
        if f.read(2) != b"PK":  # an .npz is a zip; numpy would take anything else for a pickle
            raise MotionFormatError(f"{path}: not a .npz motion file")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except _LOAD_ERRORS as exc:
        if isinstance(exc, ValueError) and "allow_pickle" in str(exc):
            raise MotionFormatError(
                f"{path}: holds Python objects (pickles); dany never unpickles a .npz"
            ) from exc
        raise MotionFormatError(f"{path}: not a readable .npz motion file ({exc})") from exc
    if "lead" not in data:
        raise MotionFormatError(f"{path}: no 'lead' array (keys: {', '.join(sorted(data)) or 'none'})")
    if "fps" not in data:
        raise MotionFormatError(f"{path}: no 'fps' value")
    src_fps = float(data["fps"])
    if not np.isfinite(src_fps) or src_fps <= 0:
        raise MotionFormatError(f"{path}: fps {src_fps} is not a positive number")
    if "joint_names" in data and tuple(str(n) for n in data["joint_names"]) != JOINT_NAMES:
        raise MotionFormatError(f"{path}: joint_names are not the SMPL-24 order of dany")
    lead = _check_joints(data["lead"], str(path), "lead")
    partner = _check_joints(data["partner"], str(path), "partner") if "partner" in data else None
    if partner is not None and len(partner) != len(lead):
        raise MotionFormatError(f"{path}: lead has {len(lead)} frames, partner {len(partner)}")
    aligned = data.get("aligned")
    if aligned is not None and aligned.shape != (len(lead),):
        raise MotionFormatError(f"{path}: aligned has shape {aligned.shape}, expected ({len(lead)},)")
    music = data.get("music")
    if music is not None and music.shape != (len(lead), MUSIC_DIM):
        raise MotionFormatError(f"{path}: music has shape {music.shape}, expected ({len(lead)}, {MUSIC_DIM})")
    troupe, troupe_aligned = _troupe(data, len(lead), path)
    take = Take(path.stem, lead, src_fps, partner, music, None if aligned is None else aligned.astype(bool))
    take.troupe, take.troupe_aligned = troupe, troupe_aligned
    return retime(take, fps) if fps is not None else take


def _troupe(data: dict, frames: int, path: Path) -> tuple[np.ndarray | None, np.ndarray | None]:
    """A file's `troupe` (T, P-1, 24, 3) and `troupe_aligned` (T, P-1), checked; (None, None) if absent."""
    troupe = data.get("troupe")
    if troupe is None:
        return None, None
    if troupe.ndim != 4 or troupe.shape[0] != frames or troupe.shape[2:] != (24, 3):
        raise MotionFormatError(f"{path}: troupe has shape {troupe.shape}, expected ({frames}, P-1, 24, 3)")
    troupe = np.stack(
        [_check_joints(troupe[:, i], str(path), f"troupe partner {i + 1}") for i in range(troupe.shape[1])],
        axis=1,
    )
    aligned = data.get("troupe_aligned")
    if aligned is not None and aligned.shape != troupe.shape[:2]:
        raise MotionFormatError(
            f"{path}: troupe_aligned has shape {aligned.shape}, expected {troupe.shape[:2]}"
        )
    return troupe, None if aligned is None else aligned.astype(bool)


def retime(take: Take, fps: float) -> Take:
    """The take resampled to fps (music features and aligned flags by nearest frame)."""
    if abs(take.fps - fps) < 1e-9:
        return take
    lead = resample(take.lead, take.fps, fps)
    partner = resample(take.partner, take.fps, fps)[: len(lead)] if take.partner is not None else None
    idx = np.minimum((np.arange(len(lead)) * take.fps / fps).round().astype(int), len(take) - 1)
    music = take.music[idx] if take.music is not None else None
    aligned = take.aligned[idx] if take.aligned is not None else None
    out = Take(take.name, lead, fps, partner, music, aligned)
    if take.troupe is not None:
        out.troupe = resample(take.troupe, take.fps, fps)[: len(lead)]
        out.troupe_aligned = take.troupe_aligned[idx] if take.troupe_aligned is not None else None
    return out


def _music_id(sequence_name: str) -> str:
    parts = sequence_name.split("_")
    if len(parts) < 7:
        raise MotionFormatError(f"AIST sequence name {sequence_name!r} has no music id (7th field)")
    return parts[6]


PICKLE_FLAG = "--aist-m"  # the command-line flag that lets a user name a trusted AIST-M pickle


def pickle_refused(path: Path) -> MotionFormatError:
    """The one-line refusal for a pickle the user did not ask for by name."""
    return MotionFormatError(
        f"{path}: not read: AIST-M .pkl/.npy files are Python pickles, which run code when loaded; "
        f"if you trust this file, pass {PICKLE_FLAG} (`dany data import FOLDER {PICKLE_FLAG} --out OUT` "
        "converts a folder of them to .npz)"
    )


def _aist_arrays(path: Path, allow_pickle: bool) -> dict:
    """The key -> value mapping of an AIST-M file; pickles only with allow_pickle, never from a .npz."""
    if path.suffix.lower() == ".npz":
        # A .npz never unpickles: its object members (a planted pickle) are refused, plain ones read.
        try:
            with np.load(path, allow_pickle=False) as f:
                return {k: f[k] for k in f.files}
        except ValueError as exc:
            if "allow_pickle" in str(exc):
                msg = f"{path}: holds Python objects (pickles); dany never unpickles a .npz"
                raise MotionFormatError(msg) from exc
            raise MotionFormatError(f"{path}: not a readable AIST-M file ({exc})") from exc
        except _LOAD_ERRORS as exc:
            raise MotionFormatError(f"{path}: not a readable AIST-M file ({exc})") from exc
    if not allow_pickle:
        # A plain (non-object) .npy array needs no pickle, but an AIST-M file is a dict: refuse
        # before numpy falls back to unpickling whatever the file holds.
        raise pickle_refused(path)
    try:
        raw = np.load(path, allow_pickle=True)
        data = raw.item() if isinstance(raw, np.ndarray) and raw.dtype == object else raw
    except (*_LOAD_ERRORS, pickle.UnpicklingError) as exc:
        raise MotionFormatError(f"{path}: not a readable AIST-M file ({exc})") from exc
    if not isinstance(data, dict):
        kind = type(data).__name__
        raise MotionFormatError(f"{path}: not a readable AIST-M file (holds a {kind}, not a dict)")
    return data


def read_aist_m(
    path: str | Path,
    fps: float | None = None,
    music_dir: str | Path | None = None,
    *,
    allow_pickle: bool = False,
) -> Take:
    """An AIST-M Lead-Partner file and its music JSON.

    AIST-M's own files are pickles (.pkl/.npy), which can run code when loaded: they are
    read only with allow_pickle, which the commands pass only from their `--aist-m` flag,
    for files the user names. An AIST-M-like .npz (the same keys as plain arrays) is read
    without pickles; a .npz is never unpickled.

    Music features come from `music_dir/<music id>.json` (`music_array`, (T,419));
    without music_dir, a `music` folder beside the file or its parent is used if present.
    """
    path = Path(path)
    data = _aist_arrays(path, allow_pickle)
    for key in ("leader_name", "lead_dancer", "partner_dancer"):
        if key not in data:
            raise MotionFormatError(f"{path}: AIST-M file lacks '{key}'")
    lead = _check_joints(data["lead_dancer"], str(path), "lead_dancer")
    partner = _check_joints(data["partner_dancer"], str(path), "partner_dancer")
    n = min(len(lead), len(partner))
    lead, partner = lead[:n], partner[:n]
    if np.ptp(lead[..., 1]) > 10:  # centimetres, not metres
        lead, partner = lead / 100.0, partner / 100.0
    name = str(data["leader_name"])
    music = None
    candidates = [Path(music_dir)] if music_dir else [path.parent / "music", path.parent.parent / "music"]
    for folder in candidates:
        jpath = folder / f"{_music_id(name)}.json"
        if jpath.exists():
            music = read_music_json(jpath, n)
            break
    else:
        if music_dir:
            raise MotionFormatError(f"{path}: no music file {candidates[0] / (_music_id(name) + '.json')}")
    take = Take(path.stem, lead, AIST_FPS, partner, music)
    return retime(take, fps) if fps is not None else take


def read_music_json(path: str | Path, n_frames: int | None = None) -> np.ndarray:
    """AIST-M music features: `music_array` (T,419), padded or trimmed to n_frames."""
    path = Path(path)
    try:
        arr = np.asarray(json.loads(path.read_text())["music_array"], dtype=np.float32)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise MotionFormatError(f"{path}: not an AIST-M music JSON with 'music_array' ({exc})") from exc
    if arr.ndim != 2 or arr.shape[1] != MUSIC_DIM:
        raise MotionFormatError(f"{path}: music_array has shape {arr.shape}, expected (T, {MUSIC_DIM})")
    if n_frames is not None:
        if len(arr) < n_frames:
            arr = np.concatenate([arr, np.repeat(arr[-1:], n_frames - len(arr), axis=0)])
        arr = arr[:n_frames]
    return arr


def _is_aist_m(path: Path) -> bool:
    suffix = path.suffix.lower()
    if suffix in (".pkl", ".npy"):
        return True
    if suffix == ".npz":  # listing a zip's members unpickles nothing
        try:
            with np.load(path, allow_pickle=False) as f:
                return "lead_dancer" in f.files
        except _LOAD_ERRORS:
            return False
    return False


def load_take(
    path: str | Path,
    fps: float | None = None,
    *,
    joint_map: str | Path | None = None,
    music_dir: str | Path | None = None,
    allow_pickle: bool = False,
) -> Take:
    """Read any supported motion file (BVH, dany .npz, AIST-M) as a Take at fps.

    allow_pickle: read AIST-M .pkl/.npy pickles (only for a file the user named with
    `--aist-m`); without it they are refused. A .npz is never unpickled.
    """
    path = Path(path)
    if not path.exists():
        raise MotionFormatError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        lead, src_fps = read_bvh(path, fps, joint_map)
        return Take(path.stem, lead, src_fps)
    if _is_aist_m(path):
        return read_aist_m(path, fps, music_dir, allow_pickle=allow_pickle)
    if suffix == ".npz":
        return read_npz(path, fps)
    raise MotionFormatError(f"{path}: unknown motion format (expected .bvh, .npz, or an AIST-M .pkl/.npy)")


_CMU_NAME = re.compile(r"^(\d+)_(\d+)")


def find_takes(folder: str | Path) -> list[tuple[str, Path, Path | None]]:
    """Pairs in a folder as (take name, lead file, partner file or None).

    CMU-style BVH pairs `<subject>_<take>...bvh`: for one take number, the lower
    subject number leads (60 leads 61). A lone BVH is a solo take. AIST-M files and
    dany .npz files are one take each (partner inside the file).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise MotionFormatError(f"{folder}: not a folder")
    takes: list[tuple[str, Path, Path | None]] = []
    groups: dict[str, list[tuple[int, Path]]] = {}
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() == ".bvh":
            m = _CMU_NAME.match(p.name)
            key, subject = (m.group(2), int(m.group(1))) if m else (p.stem, 0)
            groups.setdefault(key, []).append((subject, p))
        elif p.suffix.lower() in (".npz", ".pkl", ".npy"):
            takes.append((p.stem, p, None))
    for key, members in sorted(groups.items()):
        members.sort()
        if len(members) == 2:
            takes.append((f"take_{key}", members[0][1], members[1][1]))
        else:
            takes.extend((m[1].stem, m[1], None) for m in members)
    return takes


def load_pair(name: str, lead_path: Path, partner_path: Path | None, fps: float, **kw) -> Take:
    """A take from a lead file and an optional partner file (BVH pairs share one scale)."""
    if partner_path is None:
        take = load_take(lead_path, fps, **kw)
        take.name = name
        return take
    # One factor for both dancers keeps their sizes and the distance between them true.
    scale = 0.5 * (bvh_scale(lead_path, kw.get("joint_map")) + bvh_scale(partner_path, kw.get("joint_map")))
    lead, _ = read_bvh(lead_path, fps, kw.get("joint_map"), scale)
    partner, _ = read_bvh(partner_path, fps, kw.get("joint_map"), scale)
    n = min(len(lead), len(partner))
    if abs(len(lead) - len(partner)) > PAIR_SLACK_FRAMES:
        warnings.warn(
            f"{name}: the lead {lead_path.name} has {len(lead)} frames, the partner {partner_path.name} "
            f"{len(partner)}; both are cut to {n}",
            stacklevel=2,
        )
    return Take(name, lead[:n], fps, partner[:n])


def stature_notice(joints: np.ndarray, what: str = "the lead") -> str | None:
    """One line when the joints' median standing height is no person's in metres, else None.

    The height of a frame is its joints' vertical span; a take in millimetres or
    centimetres (or of a doll) falls outside STATURE_RANGE_M.
    """
    heights = np.ptp(np.asarray(joints, dtype=np.float64)[..., 1], axis=-1)
    height = float(np.nanmedian(heights)) if np.isfinite(heights).any() else float("nan")
    low, high = STATURE_RANGE_M
    if not np.isfinite(height) or low <= height <= high:
        return None
    unit = " is it in millimetres?" if height > 250 else " is it in centimetres?" if height > 25 else ""
    shown = f"{height:.0f}" if height >= 10 else f"{height:.2f}"
    return f"{what} is {shown} m tall:{unit} dany expects metres"
