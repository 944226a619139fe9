"""Where the follower stands, read from the lead: learnt from the pairs, causal, stream-equal."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_MODEL

from dany.engine.model.danymodel import DanyModel
from dany.engine.motion.files import read_npz
from dany.engine.motion.placement import Placement, Placer
from dany.engine.motion.pose import root_xz, to_model
from dany.engine.motion.spacing import Spacing, SpacingTracker, partner_offsets, take_features

DATA = Path(__file__).resolve().parents[1] / "data" / "cmu_salsa"
FPS = 30.0
UNSEEN = "take_10"


@pytest.fixture(scope="module")
def fitted():
    """A spacing fitted on the CMU pairs other than take_03 and take_10, and take_10 itself."""
    takes = {p.stem: read_npz(p) for p in sorted(DATA.glob("take_*.npz"))}
    train = [t for name, t in takes.items() if name not in ("take_03", UNSEEN)]
    return Spacing.fit(train), takes[UNSEEN]


def _r2(pred: np.ndarray, real: np.ndarray) -> float:
    return float(1.0 - ((pred - real) ** 2).sum() / ((real - real.mean()) ** 2).sum())


def test_the_lead_tells_how_far_away_its_partner_is_on_a_take_never_seen(fitted):
    """On a couple it never saw, the distance read from the lead alone explains a good share of how
    the real couple's distance moves (a fixed offset explains none)."""
    spacing, take = fitted
    pred = spacing.predict(take_features(take.lead))
    real = partner_offsets(take.lead, take.partner)
    assert _r2(pred[:, 2], real[:, 2]) > 0.45  # measured 0.62
    assert np.corrcoef(pred[:, 2], real[:, 2])[0, 1] > 0.75  # 0.86
    # and how far in front of the lead it stands
    assert _r2(pred[:, 1], real[:, 1]) > 0.6  # 0.81


def test_streamed_frame_by_frame_it_reads_what_the_whole_take_gives(fitted):
    spacing, take = fitted
    whole = spacing.predict(take_features(take.lead[:120]))
    tracker = SpacingTracker(spacing, FPS, smoothing_s=0.0)
    streamed = np.array([tracker.step(frame) for frame in take.lead[:120]])
    np.testing.assert_allclose(streamed[:, :2], whole[:, :2], atol=1e-9)
    np.testing.assert_allclose(streamed[:, 2], np.clip(whole[:, 2], *spacing.distance_range), atol=1e-9)


def test_a_lead_unlike_any_in_the_pairs_is_not_sent_away(fitted):
    """A glitched lead (a tracker's limb flung across the room, a frame of NaNs) asks for no more
    than the pairs' farthest distance, and the spot stays finite."""
    spacing, take = fitted
    tracker = SpacingTracker(spacing, FPS, smoothing_s=0.0)
    for frame in take.lead[:40]:
        tracker.step(frame)
    flung = take.lead[40].copy()
    flung[20:] += np.array([8.0, 3.0, -6.0])  # the arms 10 m away
    _, _, far = tracker.step(flung)
    low, high = spacing.distance_range
    assert low <= far <= high and high < 4.0
    spot = tracker.step(np.full_like(flung, np.nan))
    assert np.isfinite(spot).all()


def test_the_partner_placed_by_it_keeps_the_real_couples_distance_better(fitted):
    """The real follower's own decoded-like frames placed beside the lead: with the spacing read from
    the lead its distance to the lead follows the real couple's; with the fixed offset much less."""
    spacing, take = fitted
    lead, partner = take.lead.astype(np.float32), take.partner.astype(np.float32)
    frames = to_model(partner, FPS)
    real = np.linalg.norm(root_xz(partner) - root_xz(lead), axis=-1)
    fixed = Placement(distance=float(np.median(real)))
    read = Placement(distance=fixed.distance, spacing=spacing)
    dist = {
        name: np.linalg.norm(root_xz(Placer(p, FPS)(frames, lead)) - root_xz(lead), axis=-1)
        for name, p in (("fixed", fixed), ("read", read))
    }
    corr = {k: np.corrcoef(v, real)[0, 1] for k, v in dist.items()}
    assert corr["read"] > 0.85 and corr["read"] > corr["fixed"] + 0.2, corr  # measured 0.96, 0.59
    # and it comes in and goes out as far as the real follower does (spread 0.68 m, real 0.76; fixed 0.26)
    assert dist["read"].std() > 0.7 * real.std() > dist["fixed"].std(), (dist["read"].std(), real.std())


def test_placed_unit_by_unit_or_copied_it_places_the_same(fitted):
    spacing, take = fitted
    lead, partner = take.lead[:160].astype(np.float32), take.partner[:160].astype(np.float32)
    frames, placement = to_model(partner, FPS), Placement(spacing=spacing)
    whole = Placer(placement, FPS)(frames, lead)
    placer = Placer(placement, FPS)
    units = [placer(frames[k : k + 8], lead[k : k + 8]) for k in range(0, 80, 8)]
    trial = copy.deepcopy(placer)
    tried = trial(frames[80:], lead[80:])
    units += [placer(frames[k : k + 8], lead[k : k + 8]) for k in range(80, 160, 8)]
    np.testing.assert_array_equal(np.concatenate(units), whole)
    np.testing.assert_array_equal(tried, whole[80:])


def test_a_model_file_keeps_its_spacing(tmp_path, fitted):
    spacing, take = fitted
    model = DanyModel(TINY_MODEL, Placement(spacing=spacing)).eval()
    model.save(tmp_path / "m.pt")
    loaded = DanyModel.load(tmp_path / "m.pt")
    assert loaded.placement == model.placement
    features = take_features(take.lead[:40])
    np.testing.assert_array_equal(loaded.placement.spacing.predict(features), spacing.predict(features))


def test_a_model_file_from_before_the_spacing_places_as_before(tmp_path, fitted):
    """A file saved without a spacing loads with none, and its partner is pulled to the one learnt
    offset with the pull it always had."""
    import torch

    from dany.engine.motion.placement import FIXED_PULL, READ_PULL

    spacing, take = fitted
    model = DanyModel(TINY_MODEL, Placement(spacing=spacing)).eval()
    model.save(tmp_path / "m.pt")
    payload = torch.load(tmp_path / "m.pt", weights_only=True)
    del payload["placement"]["spacing"]
    torch.save(payload, tmp_path / "old.pt")
    old = DanyModel.load(tmp_path / "old.pt")
    assert old.placement.spacing is None
    frames, lead = to_model(take.partner[:60].astype(np.float32), FPS), take.lead[:60].astype(np.float32)
    placed = Placer(old.placement, FPS)(frames, lead)
    np.testing.assert_array_equal(placed, Placer(old.placement, FPS, pull=FIXED_PULL)(frames, lead))
    assert Placer(old.placement, FPS).pull == FIXED_PULL
    assert Placer(model.placement, FPS).pull == READ_PULL
