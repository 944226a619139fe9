"""No pickle is loaded from a motion file unless the user names it with --aist-m (never from a .npz).

Each attack file holds an object whose unpickling creates a marker file; every entry point
(load_take, find_takes + load_pair, the training loader, `dany replay`, `dany generate
--lead`, `dany view`, `dany data import`) must refuse it with one line and the marker must
never appear. With the flag a genuine AIST-M pickle still loads.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from conftest import one_line_error

from dany.engine.errors import MotionFormatError
from dany.engine.motion.files import find_takes, load_pair, load_take, read_aist_m
from dany.live.cli import main

AIST_NAME = "gBR_sGR_cAll_d04_d05_d06_mBR2_ch04"


class Planted:
    """Unpickling this calls open(marker, 'w'): the file appears if any code ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def dancers(frames: int = 60) -> tuple[np.ndarray, np.ndarray]:
    rest = np.zeros((frames, 24, 3))
    rest[..., 1] = np.linspace(0.0, 1.7, 24)
    partner = rest.copy()
    partner[..., 2] += 1.0
    return rest.reshape(frames, 72), partner.reshape(frames, 72)


def attack_files(folder: Path, marker: Path) -> list[Path]:
    """AIST-M-like .npz, dany-like .npz, .pkl and .npy, each with a planted object."""
    folder.mkdir(parents=True, exist_ok=True)
    lead, partner = dancers()
    planted = np.array([Planted(marker)], dtype=object)
    aist_npz = folder / "aist_like.npz"
    np.savez(aist_npz, leader_name=np.array(AIST_NAME), lead_dancer=planted, partner_dancer=partner)
    dany_npz = folder / "dany_like.npz"
    np.savez(dany_npz, lead=planted, fps=np.float64(30.0))
    pkl = folder / "pair.pkl"
    pkl.write_bytes(
        pickle.dumps({"leader_name": AIST_NAME, "lead_dancer": Planted(marker), "partner_dancer": partner})
    )
    npy = folder / "pair.npy"
    np.save(npy, {"leader_name": AIST_NAME, "lead_dancer": Planted(marker), "partner_dancer": lead})
    return [aist_npz, dany_npz, pkl, npy]


@pytest.fixture
def attack(tmp_path):
    marker = tmp_path / "CODE_RAN"
    files = attack_files(tmp_path / "attack", marker)
    # the attack is real: unpickling one of these files does create the marker
    probe = tmp_path / "probe"
    pickle.loads(pickle.dumps(Planted(probe))).close()
    assert probe.exists()
    yield files, marker
    assert not marker.exists(), "a planted pickle ran"


def test_load_take_refuses_every_planted_file(attack):
    files, _ = attack
    for path in files:
        with pytest.raises(MotionFormatError, match=path.name):
            load_take(path, 30.0)
    # the explicit flag opens .pkl/.npy only: a .npz is never unpickled, whatever the caller asks
    for path in files[:2]:
        with pytest.raises(MotionFormatError, match="never unpickles a .npz"):
            load_take(path, 30.0, allow_pickle=True)


def test_folder_loaders_refuse_planted_files(attack):
    from dany.engine.training.dataset import load_takes

    files, _ = attack
    folder = files[0].parent
    takes = find_takes(folder)
    assert sorted(lead.name for _, lead, _ in takes) == sorted(p.name for p in files)
    for name, lead, partner in takes:
        with pytest.raises(MotionFormatError, match=lead.name):
            load_pair(name, lead, partner, 30.0)
    with pytest.raises(MotionFormatError):
        load_takes(folder, 30.0)  # the training and evaluation loader


def test_commands_refuse_planted_files_in_one_line(attack, tmp_path, capsys, tiny_model_path):
    files, _ = attack
    for path in files:
        assert main(["replay", str(path), "--count", "1", "--osc-out", "127.0.0.1:9", "--quiet"]) == 2
        one_line_error(capsys, "dany replay: error:", path.name)
        out = tmp_path / "partner.npz"
        argv = ["generate", "--lead", str(path), "--out", str(out), "--checkpoint", str(tiny_model_path)]
        assert main(argv) == 2
        one_line_error(capsys, "dany generate: error:", path.name)
        assert not out.exists()
        assert main(["view", str(path), "--png", str(tmp_path / "f.png")]) == 2
        one_line_error(capsys, "dany view: error:", path.name)
    for path in files[:2]:  # --aist-m does not open a .npz's pickles
        assert main(["replay", str(path), "--aist-m", "--count", "1", "--osc-out", "127.0.0.1:9"]) == 2
        one_line_error(capsys, path.name)
    assert main(["data", "import", str(files[0].parent), "--out", str(tmp_path / "out")]) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]  # after the progress bar
    assert last.startswith("dany data: error:") and "pickles" in last
    only_pickles = tmp_path / "only_pickles"
    only_pickles.mkdir()
    files[2].rename(only_pickles / files[2].name)
    assert main(["data", "import", str(only_pickles), "--out", str(tmp_path / "out")]) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert "pair.pkl: not read" in last and "--aist-m" in last
    assert not list((tmp_path / "out").glob("*.npz"))


def test_pickle_refusal_names_the_flag(tmp_path):
    path = tmp_path / "pair.pkl"
    path.write_bytes(pickle.dumps({"leader_name": AIST_NAME}))
    with pytest.raises(MotionFormatError, match=r"pair.pkl: not read: .*pickles.*--aist-m"):
        read_aist_m(path)


def genuine_aist(folder: Path, suffix: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    lead, partner = dancers()
    path = folder / f"pair_000{suffix}"
    data = {"leader_name": AIST_NAME, "lead_dancer": lead, "partner_dancer": partner}
    if suffix == ".npy":
        np.save(path, data)
    else:
        path.write_bytes(pickle.dumps(data))
    return path


def test_with_the_flag_a_genuine_aist_m_pickle_still_loads(tmp_path, capsys):
    npy = genuine_aist(tmp_path / "aist", ".npy")
    genuine_aist(tmp_path / "aist", ".pkl")
    take = load_take(npy, 30.0, allow_pickle=True)
    assert take.lead.shape == take.partner.shape == (30, 24, 3)
    out = tmp_path / "out"
    assert main(["data", "import", str(tmp_path / "aist"), "--aist-m", "--out", str(out)]) == 0
    assert [p.name for p in out.glob("*.npz")] == ["pair_000.npz"]  # .npy and .pkl: one take name
    # what dany wrote is a plain .npz: read again without any flag
    assert load_take(out / "pair_000.npz").partner is not None
    capsys.readouterr()
    assert main(["replay", str(npy), "--aist-m", "--count", "2", "--osc-out", "127.0.0.1:9", "--quiet"]) == 0


def test_an_aist_m_like_npz_without_pickles_is_read_without_them(tmp_path):
    lead, partner = dancers()
    path = tmp_path / "aist_plain.npz"
    np.savez(path, leader_name=np.array(AIST_NAME), lead_dancer=lead, partner_dancer=partner)
    take = load_take(path, 30.0)
    assert take.lead.shape == (30, 24, 3) and take.partner is not None
