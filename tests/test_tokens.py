"""The diffusion token layout: upper-body units then lower-body units."""

import torch

from dany.engine.model.tokens import (
    from_tokens,
    halves,
    history_mask,
    newest,
    newest_mask,
    newest_positions,
    to_tokens,
    token_mask,
    unit_count,
)


def _units(b=2, n=3, c=4):
    # value = 100 * unit + 10 * half + channel, so every position is recognisable
    unit = torch.arange(n).view(1, n, 1, 1) * 100.0
    half = torch.arange(2).view(1, 1, 2, 1) * 10.0
    return (unit + half + torch.arange(c).view(1, 1, 1, c)).expand(b, -1, -1, -1).clone()


def test_round_trip_and_order():
    units = _units()
    tokens = to_tokens(units)
    assert tokens.shape == (2, 6, 4) and unit_count(tokens) == 3
    assert tokens[0, :, 0].tolist() == [0, 100, 200, 10, 110, 210]  # upper units, then lower units
    assert torch.equal(from_tokens(tokens), units)
    upper, lower = halves(tokens)
    assert torch.equal(upper, units[:, :, 0]) and torch.equal(lower, units[:, :, 1])


def test_newest_unit():
    tokens = to_tokens(_units())
    assert newest_positions(3) == (2, 5)
    assert torch.equal(newest(tokens), _units()[:, -1])


def test_masks():
    units = torch.tensor([[True, False, True]])
    assert token_mask(units).tolist() == [[True, False, True, True, False, True]]
    assert newest_mask(3).tolist() == [[False, False, True, False, False, True]]
    assert history_mask(3).tolist() == [[True, True, False, True, True, False]]
    assert not history_mask(1).any() and newest_mask(1).all()
    tokens = to_tokens(_units(b=1))
    assert torch.equal(tokens[newest_mask(3)], newest(tokens)[0])
