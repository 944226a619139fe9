"""Motion files in and out: resampling, the .npz contract, AIST-M files and `dany data import`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from dany.engine.errors import MotionFormatError
from dany.engine.motion.files import (
    find_takes,
    load_take,
    read_aist_m,
    read_bvh,
    read_npz,
    resample,
    save_take,
)
from dany.engine.motion.skeleton import JOINT_NAMES
from dany.engine.motion.take import Take
from dany.live.cli import main

AIST_NAME = "gBR_sGR_cAll_d04_d05_d06_mBR2_ch04"

# A small skeleton with the CMU joint names (subjects 60/61), offsets in arbitrary file units.
# (name, parent, offset); every joint rotates in ZXY order, the root also translates.
CMU_JOINTS: list[tuple[str, str | None, tuple[float, float, float]]] = [
    ("hip", None, (0, 0, 0)),
    ("abdomen", "hip", (0, 8, 0)),
    ("chest", "abdomen", (0, 8, 0)),
    ("neck", "chest", (0, 8, 0)),
    ("head", "neck", (0, 4, 0)),
]
for side, sign in (("l", 1), ("r", -1)):
    CMU_JOINTS += [
        (f"{side}Collar", "chest", (2 * sign, 6, 0)),
        (f"{side}Shldr", f"{side}Collar", (4 * sign, 0, 0)),
        (f"{side}ForeArm", f"{side}Shldr", (10 * sign, 0, 0)),
        (f"{side}Hand", f"{side}ForeArm", (10 * sign, 0, 0)),
        (f"{side}Mid1", f"{side}Hand", (3 * sign, 0, 0)),
        (f"{side}Thigh", "hip", (3 * sign, -2, 0)),
        (f"{side}Shin", f"{side}Thigh", (0, -16, 0)),
        (f"{side}Foot", f"{side}Shin", (0, -16, 0)),
    ]
# End sites: head top at y=32 and toes at y=-36 make a rest stature of 68 units.
CMU_END_SITES = {
    "head": (0, 4, 0),
    "lFoot": (0, -2, 4),
    "rFoot": (0, -2, 4),
    "lMid1": (1, 0, 0),
    "rMid1": (-1, 0, 0),
}
CMU_STATURE_UNITS = 68.0
HIP_HEIGHT_UNITS = 36.0


def cmu_hierarchy() -> str:
    children: dict[str | None, list[tuple[str, tuple[float, float, float]]]] = {}
    for name, parent, offset in CMU_JOINTS:
        children.setdefault(parent, []).append((name, offset))

    def block(name: str, offset: tuple[float, float, float], depth: int, root: bool) -> list[str]:
        pad = "  " * depth
        channels = "6 Xposition Yposition Zposition" if root else "3"
        lines = [
            f"{pad}{'ROOT' if root else 'JOINT'} {name}",
            f"{pad}{{",
            f"{pad}  OFFSET {offset[0]} {offset[1]} {offset[2]}",
            f"{pad}  CHANNELS {channels} Zrotation Xrotation Yrotation",
        ]
        for child, child_offset in children.get(name, []):
            lines += block(child, child_offset, depth + 1, False)
        if name in CMU_END_SITES:
            e = CMU_END_SITES[name]
            lines += [f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {e[0]} {e[1]} {e[2]}", f"{pad}  }}"]
        return lines + [f"{pad}}}"]

    return "\n".join(["HIERARCHY", *block("hip", (0, 0, 0), 0, True)]) + "\n"


def write_cmu_bvh(path: Path, frames: int = 48, x0: float = 0.0, fps: float = 120.0) -> Path:
    """A CMU-named dancer walking along +z at 20 units/s with a swaying spine, at `fps`."""
    t = np.arange(frames) / fps
    motion = np.zeros((frames, 3 + 3 * len(CMU_JOINTS)))
    motion[:, 0] = x0
    motion[:, 1] = HIP_HEIGHT_UNITS
    motion[:, 2] = 20.0 * t
    motion[:, 6] = 10.0 * np.sin(2 * np.pi * t)  # abdomen z rotation
    rows = "\n".join(" ".join(f"{v:.5f}" for v in r) for r in motion)
    path.write_text(f"{cmu_hierarchy()}MOTION\nFrames: {frames}\nFrame Time: {1 / fps:.7f}\n{rows}\n")
    return path


# ---- resampling --------------------------------------------------------------------------------


def test_downsample_120_to_30_follows_a_sine():
    t = np.arange(600) / 120.0
    out = resample(np.sin(2 * np.pi * t), 120.0, 30.0)
    assert len(out) == 150
    expected = np.sin(2 * np.pi * np.arange(150) / 30.0)
    np.testing.assert_allclose(out[8:-8], expected[8:-8], atol=5e-3)
    np.testing.assert_allclose(out, expected, atol=0.05)


def test_upsample_24_to_30_follows_a_sine():
    t = np.arange(240) / 24.0
    out = resample(np.sin(np.pi * t), 24.0, 30.0)
    assert len(out) == 300
    expected = np.sin(np.pi * np.arange(300) / 30.0)
    np.testing.assert_allclose(out[8:-8], expected[8:-8], atol=5e-3)
    np.testing.assert_allclose(out, expected, atol=0.05)


def test_linear_motion_stays_linear_up_to_the_edges():
    t = np.arange(100) / 24.0
    joints = np.zeros((100, 24, 3), dtype=np.float32)
    joints[..., 0] = (0.3 * t + 1.0)[:, None]
    joints[..., 1] = 0.9
    out = resample(joints, 24.0, 30.0)
    assert out.shape == (125, 24, 3) and out.dtype == np.float32
    tt = np.arange(125) / 30.0
    np.testing.assert_allclose(out[..., 0], np.repeat((0.3 * tt + 1.0)[:, None], 24, 1), atol=5e-3)
    np.testing.assert_allclose(out[..., 1], 0.9, atol=1e-3)


@pytest.mark.parametrize(
    ("frames", "src", "dst"), [(101, 120, 30), (7, 24, 30), (600, 120, 30), (33, 60, 25)]
)
def test_output_length_is_ceil_of_duration_times_rate(frames, src, dst):
    assert len(resample(np.zeros((frames, 3)), src, dst)) == math.ceil(frames * dst / src)


def test_downsampling_filters_instead_of_dropping_frames():
    alternating = np.where(np.arange(300) % 2 == 0, 1.0, -1.0)  # 30 Hz at 60 fps: above the new Nyquist
    out = resample(alternating, 60.0, 30.0)
    assert len(out) == 150
    assert np.abs(out[10:-10]).max() < 0.05  # frame dropping would give +1 everywhere


def test_same_rate_is_a_copy():
    x = np.random.default_rng(0).normal(size=(20, 24, 3)).astype(np.float32)
    out = resample(x, 30.0, 30.0)
    assert np.array_equal(out, x) and out is not x


# ---- the .npz contract --------------------------------------------------------------------------


def random_take(frames: int = 40, fps: float = 30.0) -> Take:
    rng = np.random.default_rng(1)
    lead = rng.normal(size=(frames, 24, 3)).astype(np.float32)
    partner = rng.normal(size=(frames, 24, 3)).astype(np.float32)
    aligned = rng.random(frames) < 0.5
    music = rng.normal(size=(frames, 419)).astype(np.float32)
    return Take("t", lead, fps, partner, music, aligned)


def test_npz_round_trip_keeps_arrays_exactly(tmp_path):
    take = random_take()
    path = tmp_path / "session_3.npz"
    save_take(path, take)
    with np.load(path, allow_pickle=False) as f:
        assert {"lead", "partner", "aligned", "fps", "joint_names", "music"} <= set(f.files)
        assert f["lead"].dtype == np.float32 and f["aligned"].dtype == bool
        assert tuple(f["joint_names"]) == JOINT_NAMES
    back = read_npz(path)
    assert back.name == "session_3" and back.fps == 30.0
    assert np.array_equal(back.lead, take.lead)
    assert np.array_equal(back.partner, take.partner)
    assert np.array_equal(back.aligned, take.aligned)
    assert np.array_equal(back.music, take.music)
    assert not list(tmp_path.glob("*.part*"))


def test_solo_npz_has_no_partner(tmp_path):
    take = random_take()
    save_take(tmp_path / "solo.npz", Take("solo", take.lead, 60.0))
    back = read_npz(tmp_path / "solo.npz")
    assert back.partner is None and back.aligned is None and back.fps == 60.0
    assert np.array_equal(back.lead, take.lead)


def test_npz_read_at_other_rate_resamples_everything(tmp_path):
    take = random_take(frames=60, fps=60.0)
    save_take(tmp_path / "fast.npz", take)
    back = read_npz(tmp_path / "fast.npz", fps=30.0)
    assert back.fps == 30.0
    assert back.lead.shape == back.partner.shape == (30, 24, 3)
    assert np.array_equal(back.music, take.music[::2])
    assert np.array_equal(back.aligned, take.aligned[::2])


def write_npz(path: Path, **arrays) -> Path:
    base = {
        "lead": np.zeros((10, 24, 3), np.float32),
        "fps": np.float64(30.0),
        "joint_names": np.array(JOINT_NAMES),
    }
    base.update(arrays)
    np.savez(path, **{k: v for k, v in base.items() if v is not None})
    return path


def nan_at(frame: int) -> np.ndarray:
    a = np.zeros((10, 24, 3), np.float32)
    a[frame, 5, 1] = np.nan
    return a


@pytest.mark.parametrize(
    ("arrays", "problem"),
    [
        ({"lead": None}, "no 'lead' array"),
        ({"fps": None}, "no 'fps'"),
        ({"fps": np.float64(0.0)}, "not a positive number"),
        ({"lead": np.zeros((10, 23, 3), np.float32)}, r"lead has shape \(10, 23, 3\)"),
        ({"lead": np.zeros((10, 24), np.float32)}, r"lead has shape \(10, 24\)"),
        ({"lead": np.zeros((0, 24, 3), np.float32)}, "no frames"),
        ({"lead": nan_at(7)}, "lead holds NaN or Inf \\(first at frame 7\\)"),
        ({"partner": nan_at(2)}, "partner holds NaN"),
        ({"partner": np.zeros((9, 24, 3), np.float32)}, "lead has 10 frames, partner 9"),
        ({"joint_names": np.array(JOINT_NAMES[::-1])}, "joint_names"),
    ],
)
def test_bad_npz_names_the_file_and_problem(tmp_path, arrays, problem):
    path = write_npz(tmp_path / "bad_take.npz", **arrays)
    with pytest.raises(MotionFormatError, match=problem) as err:
        read_npz(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 broken zip", np.random.default_rng(2).bytes(500)])
def test_corrupt_npz_names_the_file(tmp_path, content):
    path = tmp_path / "corrupt.npz"
    path.write_bytes(content)
    with pytest.raises(MotionFormatError) as err:
        read_npz(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("keep", [0.5, 0.98])
def test_truncated_npz_download_names_the_file(tmp_path, keep):
    good = tmp_path / "good.npz"
    save_take(good, random_take())
    data = good.read_bytes()
    path = tmp_path / "cut.npz"
    path.write_bytes(data[: int(len(data) * keep)])
    for reader in (read_npz, load_take):
        with pytest.raises(MotionFormatError, match="cut.npz"):
            reader(path)


def test_npz_with_a_damaged_member_names_the_file(tmp_path):
    path = tmp_path / "damaged.npz"
    save_take(path, random_take())
    data = bytearray(path.read_bytes())
    data[400:420] = bytes(20)
    path.write_bytes(bytes(data))
    with pytest.raises(MotionFormatError, match="damaged.npz"):
        read_npz(path)


def test_npz_with_pickled_objects_is_refused(tmp_path):
    path = tmp_path / "pickled.npz"
    np.savez(path, lead=np.array([{"evil": 1}], dtype=object), fps=np.float64(30.0))
    with pytest.raises(MotionFormatError, match=str(path)):
        read_npz(path)


def test_flat_72_column_joints_are_accepted(tmp_path):
    lead = np.arange(10 * 72, dtype=np.float32).reshape(10, 72)
    back = read_npz(write_npz(tmp_path / "flat.npz", lead=lead))
    assert np.array_equal(back.lead, lead.reshape(10, 24, 3))


# ---- AIST-M -------------------------------------------------------------------------------------


def aist_dancers(frames: int = 120, unit: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(frames) / 60.0
    rest = np.zeros((24, 3))
    rest[:, 1] = np.linspace(0.0, 1.7, 24)
    lead = np.repeat(rest[None], frames, 0)
    lead[..., 0] += 0.2 * np.sin(2 * np.pi * 0.5 * t)[:, None]  # sway at 0.5 Hz
    partner = lead.copy()
    partner[..., 2] += 1.0
    return (lead * unit).reshape(frames, 72), (partner * unit).reshape(frames, 72)


def write_aist(folder: Path, frames: int = 120, unit: float = 1.0, music_frames: int | None = None) -> Path:
    lead, partner = aist_dancers(frames, unit)
    path = folder / "pair_000.npy"
    np.save(path, {"leader_name": AIST_NAME, "lead_dancer": lead, "partner_dancer": partner})
    music = np.arange((music_frames or frames) * 419, dtype=np.float32).reshape(-1, 419)
    (folder / "music_dir").mkdir(exist_ok=True)
    (folder / "music_dir" / "mBR2.json").write_text(json.dumps({"music_array": music.tolist()}))
    return path


def test_aist_m_reader_resamples_to_30_fps_with_music(tmp_path):
    path = write_aist(tmp_path)
    take = read_aist_m(path, fps=30.0, music_dir=tmp_path / "music_dir", allow_pickle=True)
    assert take.fps == 30.0
    assert take.lead.shape == take.partner.shape == (60, 24, 3)
    assert take.music.shape == (60, 419)
    music = np.arange(120 * 419, dtype=np.float32).reshape(120, 419)
    assert np.array_equal(take.music, music[::2])  # frame n at 30 fps is frame 2n at 60 fps
    lead, partner = aist_dancers()
    np.testing.assert_allclose(take.lead[4:-4], lead.reshape(120, 24, 3)[::2][4:-4], atol=5e-3)
    np.testing.assert_allclose(take.partner[..., 2] - take.lead[..., 2], 1.0, atol=1e-4)


def test_aist_m_in_centimetres_is_read_in_metres(tmp_path):
    path = write_aist(tmp_path, unit=100.0)
    take = read_aist_m(path, music_dir=tmp_path / "music_dir", allow_pickle=True)
    assert take.fps == 60.0 and len(take) == 120
    np.testing.assert_allclose(take.lead.reshape(120, 72), aist_dancers()[0], atol=1e-5)


def test_aist_m_music_is_padded_to_the_motion(tmp_path):
    path = write_aist(tmp_path, music_frames=100)
    take = read_aist_m(path, music_dir=tmp_path / "music_dir", allow_pickle=True)
    assert take.music.shape == (120, 419)
    assert np.array_equal(take.music[100:], np.repeat(take.music[99:100], 20, 0))


def test_aist_m_found_by_load_take_with_music_folder_beside_it(tmp_path):
    path = write_aist(tmp_path)
    (tmp_path / "music_dir").rename(tmp_path / "music")
    take = load_take(path, 30.0, allow_pickle=True)
    assert take.lead.shape == (60, 24, 3) and take.music is not None and take.music.shape == (60, 419)


def test_aist_m_missing_music_file_is_named(tmp_path):
    path = write_aist(tmp_path)
    (tmp_path / "music_dir" / "mBR2.json").unlink()
    with pytest.raises(MotionFormatError, match="mBR2.json"):
        read_aist_m(path, music_dir=tmp_path / "music_dir", allow_pickle=True)


def test_aist_m_missing_key_names_the_file(tmp_path):
    path = tmp_path / "half.npy"
    np.save(path, {"leader_name": AIST_NAME, "lead_dancer": aist_dancers()[0]})
    with pytest.raises(MotionFormatError, match="half.npy.*partner_dancer"):
        read_aist_m(path, allow_pickle=True)


@pytest.mark.parametrize(
    ("name", "content"), [("junk.npy", np.random.default_rng(3).bytes(300)), ("junk.pkl", b"")]
)
def test_unreadable_aist_m_file_names_it(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(MotionFormatError, match=f"{name}.*not a readable AIST-M file"):
        load_take(path, allow_pickle=True)


def test_aist_m_bad_music_shape_is_named(tmp_path):
    path = write_aist(tmp_path)
    (tmp_path / "music_dir" / "mBR2.json").write_text(json.dumps({"music_array": [[0.0] * 418] * 5}))
    with pytest.raises(MotionFormatError, match=r"mBR2.json.*\(5, 418\)"):
        read_aist_m(path, music_dir=tmp_path / "music_dir", allow_pickle=True)


# ---- finding takes and `dany data import` -------------------------------------------------------


def test_find_takes_pairs_lead_60_with_follow_61_and_keeps_lone_files_solo(tmp_path):
    for name in (
        "61_01_scaled.bvh",
        "60_01_scaled.bvh",
        "60_02.bvh",
        "61_02.bvh",
        "60_07_alone.bvh",
        "notes.txt",
    ):
        (tmp_path / name).write_text("")
    (tmp_path / "session.npz").write_bytes(b"")
    takes = find_takes(tmp_path)
    as_names = [(n, lead.name, partner.name if partner else None) for n, lead, partner in takes]
    assert sorted(as_names) == sorted(
        [
            ("session", "session.npz", None),
            ("take_01", "60_01_scaled.bvh", "61_01_scaled.bvh"),
            ("take_02", "60_02.bvh", "61_02.bvh"),
            ("60_07_alone", "60_07_alone.bvh", None),
        ]
    )


def test_find_takes_on_a_file_is_an_error(tmp_path):
    (tmp_path / "x.bvh").write_text("")
    with pytest.raises(MotionFormatError, match="not a folder"):
        find_takes(tmp_path / "x.bvh")


def test_cmu_named_skeleton_is_recognised_and_scaled_to_stature(tmp_path):
    joints, fps = read_bvh(write_cmu_bvh(tmp_path / "60_01.bvh", frames=8))
    assert fps == 120.0 and joints.shape == (8, 24, 3)
    scale = 1.70 / CMU_STATURE_UNITS
    j = JOINT_NAMES.index
    np.testing.assert_allclose(joints[0, j("pelvis")], [0, HIP_HEIGHT_UNITS * scale, 0], atol=1e-5)
    np.testing.assert_allclose(
        joints[0, j("left_foot")], [3 * scale, 0, 4 * scale], atol=1e-5
    )  # lFoot end site
    np.testing.assert_allclose(joints[0, j("right_hip")], [-3 * scale, 34 * scale, 0], atol=1e-5)
    np.testing.assert_allclose(joints[0, j("spine3")], [0, 56 * scale, 0], atol=1e-5)  # mean of chest, neck
    np.testing.assert_allclose(joints[0, j("left_hand")], [29 * scale, 58 * scale, 0], atol=1e-5)  # lMid1


def test_data_import_writes_one_readable_npz_per_take(tmp_path, capsys):
    src = tmp_path / "cmu_pairs"
    src.mkdir()
    for k in ("01", "02"):
        write_cmu_bvh(src / f"60_{k}_scaled.bvh", frames=48 + 8 * int(k))
        write_cmu_bvh(src / f"61_{k}_scaled.bvh", frames=48 + 8 * int(k), x0=40.0)
    write_cmu_bvh(src / "60_05_scaled.bvh", frames=40)
    out = tmp_path / "out"
    assert main(["data", "import", str(src), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.glob("*.npz")) == ["60_05_scaled.npz", "take_01.npz", "take_02.npz"]
    assert (out / "ACKNOWLEDGEMENT.txt").exists()
    scale = 1.70 / CMU_STATURE_UNITS
    for k, frames in (("01", 56), ("02", 64)):
        take = read_npz(out / f"take_{k}.npz")
        assert take.fps == 30.0
        assert take.lead.shape == take.partner.shape == (math.ceil(frames / 4), 24, 3)
        # One scale for both dancers: the 40-unit gap between them is 40 * scale metres.
        np.testing.assert_allclose(take.partner[:, 0, 0] - take.lead[:, 0, 0], 40 * scale, atol=1e-4)
        np.testing.assert_allclose(take.lead[:, 0, 1], HIP_HEIGHT_UNITS * scale, atol=1e-4)
        # Walking along +z at 20 units/s survives resampling to 30 fps.
        np.testing.assert_allclose(take.lead[:, 0, 2], 20 * scale * np.arange(len(take)) / 30.0, atol=1e-3)
    solo = read_npz(out / "60_05_scaled.npz")
    assert solo.partner is None and solo.lead.shape == (10, 24, 3)
    assert "wrote 3 takes" in capsys.readouterr().out


def test_data_import_of_an_empty_folder_is_a_user_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["data", "import", str(tmp_path / "empty"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no BVH" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("fps", ["0", "-30", "nan", "inf"])
def test_data_import_with_a_bad_frame_rate_is_a_one_line_error(tmp_path, capsys, fps):
    src = tmp_path / "src"
    src.mkdir()
    write_cmu_bvh(src / "60_01.bvh")
    assert main(["data", "import", str(src), "--out", str(tmp_path / "out"), "--fps", fps]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dany data: error: --fps must be a positive number") and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_data_import_makes_its_output_folder_only_inside_an_existing_one(tmp_path, capsys):
    src = tmp_path / "src"
    src.mkdir()
    write_cmu_bvh(src / "60_01.bvh")
    assert main(["data", "import", str(src), "--out", "/nonexistent/dir/out"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "dany data: error: --out /nonexistent/dir/out: folder /nonexistent/dir does not exist"
    assert not Path("/nonexistent").exists()
    assert main(["data", "import", str(src), "--out", str(tmp_path / "new")]) == 0  # one level is made
    assert (tmp_path / "new" / "60_01.npz").exists()


def test_data_import_warns_when_a_pair_is_cut_to_the_shorter_dancer(tmp_path, capsys):
    src = tmp_path / "src"
    src.mkdir()
    write_cmu_bvh(src / "60_01.bvh", frames=48)
    write_cmu_bvh(src / "61_01.bvh", frames=80, x0=40.0)
    assert main(["data", "import", str(src), "--out", str(tmp_path / "out")]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert warnings == [
        "dany data: warning: take_01: the lead 60_01.bvh has 12 frames, the partner 61_01.bvh 20; "
        "both are cut to 12"
    ]
    assert len(read_npz(tmp_path / "out" / "take_01.npz")) == 12


def test_data_import_help_points_at_the_contract(capsys):
    with pytest.raises(SystemExit):
        main(["data", "import", "--help"])
    out = capsys.readouterr().out
    assert "DESIGN.md" not in out and "docs/contracts.md" in out
    assert (Path(__file__).resolve().parents[1] / "docs" / "contracts.md").is_file()
