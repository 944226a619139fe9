"""`dany export`: BVH read back by dany's own reader, VMC played to a socket and decoded, one-line errors."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from conftest import one_line_error

from dany.engine.motion.files import load_take, read_bvh, save_take
from dany.engine.motion.rotations import solve_rotations
from dany.engine.motion.skeleton import BONES
from dany.engine.motion.take import Take
from dany.live.cli import main
from dany.live.osc_in import LeadFrame
from dany.live.vmc import VmcDecoder

CMU = Path(__file__).resolve().parent.parent / "data" / "cmu_salsa"


@pytest.fixture(scope="module")
def couple(tmp_path_factory) -> tuple[Path, Take]:
    """A generated-like file: a lead, a partner, aligned flags, at 30 fps."""
    real = load_take(CMU / "take_10.npz")
    n = 150
    take = Take("couple", real.lead[:n], real.fps, partner=real.partner[:n], aligned=np.arange(n) % 16 < 8)
    path = tmp_path_factory.mktemp("export") / "couple.npz"
    save_take(path, take)
    return path, take


def assert_close_where_rigid(back: np.ndarray, joints: np.ndarray) -> None:
    """Within a centimetre on the frames whose bones keep their length (within 3 mm), as write_bvh promises."""
    joints = joints.astype(np.float64)
    rest = solve_rotations(joints).rest
    stretch = np.stack(
        [np.abs(np.linalg.norm(joints[:, j] - joints[:, p], axis=-1) - rest.lengths[j]) for j, p in BONES], 1
    )
    rigid = stretch.max(axis=1) < 0.003
    err = np.linalg.norm(back - joints, axis=-1)
    assert rigid.mean() > 0.5 and err[rigid].max() < 0.01, (rigid.mean(), err[rigid].max())
    assert np.median(err) < 0.001


def test_bvh_of_the_partner_reads_back_within_a_centimetre(couple, tmp_path, capsys):
    path, take = couple
    out = tmp_path / "partner.bvh"
    assert main(["export", str(path), "--bvh", str(out)]) == 0  # the partner by default
    assert "partner of couple" in capsys.readouterr().err
    joints, fps = read_bvh(out)
    assert fps == pytest.approx(take.fps)
    assert_close_where_rigid(joints, take.partner)


def test_bvh_of_both_is_two_files_in_one_world_frame(couple, tmp_path, capsys):
    path, take = couple
    out = tmp_path / "sub" / "duet.bvh"  # one missing folder is made
    assert main(["export", str(path), "--bvh", str(out), "--who", "both"]) == 0
    err_line = capsys.readouterr().err
    lead_path, partner_path = tmp_path / "sub" / "duet_lead.bvh", tmp_path / "sub" / "duet_partner.bvh"
    assert str(lead_path) in err_line and str(partner_path) in err_line
    assert not out.exists()
    for p, want in ((lead_path, take.lead), (partner_path, take.partner)):
        joints, _ = read_bvh(p)
        assert_close_where_rigid(joints, want)
        assert "ROOT pelvis" in p.read_text()[:200]


def test_bvh_of_the_lead(couple, tmp_path):
    path, take = couple
    out = tmp_path / "lead.bvh"
    assert main(["export", str(path), "--bvh", str(out), "--who", "lead", "--quiet"]) == 0
    joints, _ = read_bvh(out)
    assert_close_where_rigid(joints, take.lead)


def test_vmc_export_plays_the_file_to_a_socket_at_its_rate(couple, capsys):
    path, take = couple
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    port = rx.getsockname()[1]
    got: list[bytes] = []

    def receive() -> None:
        try:
            while len(got) < len(take):
                got.append(rx.recv(65536))
        except OSError:
            pass

    thread = threading.Thread(target=receive)
    thread.start()
    try:
        assert main(["export", str(path), "--vmc", f"127.0.0.1:{port}", "--speed", "10", "--quiet"]) == 0
        thread.join(5.0)
    finally:
        rx.close()
    assert len(got) == len(take)
    decoder = VmcDecoder()
    frames = [r for d in got for r in decoder(d, 0.0, ("127.0.0.1", 1))]
    assert all(isinstance(f, LeadFrame) for f in frames) and len(frames) == len(take)
    # /VMC/Ext/T is the slot: frame k at k / (fps * speed)
    np.testing.assert_allclose([f.time for f in frames], np.arange(len(take)) / (take.fps * 10), atol=1e-5)
    joints = np.array([f.joints for f in frames])
    err = np.linalg.norm(joints - take.partner, axis=-1)
    assert err.max() < 0.03, err.max(axis=0)


def test_help_imports_nothing_heavy():
    code = (
        "import contextlib, io, sys\nfrom dany.live.cli import main\nout = io.StringIO()\n"
        "with contextlib.redirect_stdout(out):\n    try:\n        main(['export', '--help'])\n"
        "    except SystemExit:\n        pass\n"
        "assert 'both' in out.getvalue() and '_lead.bvh' in out.getvalue()\n"
        "print([m for m in ('torch', 'scipy', 'numpy', 'librosa', 'matplotlib') if m in sys.modules])"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.stdout.strip().splitlines()[-1] == "[]", done.stderr


@pytest.fixture(scope="module")
def solo(tmp_path_factory) -> Path:
    real = load_take(CMU / "take_10.npz")
    path = tmp_path_factory.mktemp("solo") / "solo.npz"
    save_take(path, Take("solo", real.lead[:40], real.fps))
    return path


@pytest.mark.parametrize(
    "argv, needles",
    [
        ([], ("give one of --bvh OUT.bvh or --vmc HOST:PORT",)),
        (["--bvh", "{tmp}/a.bvh", "--vmc", "127.0.0.1:39540"], ("give one of",)),
        (["--bvh", "{tmp}/a.txt"], ("must be a .bvh file",)),
        (["--bvh", "{tmp}/no/such/a.bvh"], ("does not exist",)),
        (["--vmc", "127.0.0.1:70000"], ("--vmc", "port must be a number")),
        (["--vmc", "127.0.0.1:39540", "--who", "both"], ("--vmc sends one performer",)),
        (["--bvh", "{tmp}/a.bvh", "--loop"], ("--loop and --speed are for --vmc",)),
        (["--vmc", "127.0.0.1:39540", "--speed", "0"], ("--speed must be above 0",)),
    ],
)
def test_bad_options_are_one_line_errors(argv, needles, couple, tmp_path, capsys):
    path, _ = couple
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(["export", str(path), *argv]) == 2
    one_line_error(capsys, "dany export: error:", *needles)


def test_a_solo_file_has_no_partner_to_export(solo, tmp_path, capsys):
    assert main(["export", str(solo), "--bvh", str(tmp_path / "x.bvh"), "--who", "partner"]) == 2
    one_line_error(capsys, "no partner in this file", "--who lead")
    assert main(["export", str(solo), "--bvh", str(tmp_path / "x.bvh")]) == 0  # the lead by default
    assert (tmp_path / "x.bvh").exists()


def test_a_missing_file_is_one_line(tmp_path, capsys):
    assert main(["export", str(tmp_path / "none.npz"), "--bvh", str(tmp_path / "x.bvh")]) == 2
    one_line_error(capsys, "no such file")
