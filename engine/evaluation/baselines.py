"""Baseline partners run through the same evaluation as DanY.

- copy the lead: the lead's pose as an aligned partner copies it, on every unit
  (the paper's lower bound);
- mirror the lead: its left/right mirror image about the lead's own sagittal plane;
- nearest-neighbour retrieval: for each lead unit, the real partner unit that went
  with the closest lead unit of the training pairs;
- random walk over the codebook: random code indices that persist a while, decoded;
- the paper's Table 5 ablations: DPGD alone (no DMTD) and DMTD from pure noise
  (no DPGD), as stream-engine variants.

Every baseline returns world joints (T, 24, 3) at the model frame rate, placed
where the generated partner would stand (the model's placement), so duet metrics
compare like with like.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from dany.engine.evaluation.metrics import canonical_pose
from dany.engine.model.danymodel import DanyModel
from dany.engine.motion.blend import SeamBlender
from dany.engine.motion.placement import Placer
from dany.engine.motion.pose import to_model, turn_root_motion
from dany.engine.motion.skeleton import mirror
from dany.engine.motion.take import Take
from dany.engine.runtime import offline
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.stream import StreamEngine, Window


def place(
    model: DanyModel, poses: np.ndarray, lead: np.ndarray, *, unit: int | None = None, lock_feet: bool = True
) -> np.ndarray:
    """Model frames (T, 25, 3) stood where the stream engine stands the partner for this lead.

    The engine's own Placer. With `unit` (units cut from different sequences), the frames
    are first joined by `SeamBlender` at every unit seam, in the model frame, so the
    placement plants the feet of the joined motion. `lock_feet=False`: the pose exactly as
    given (the lead's own motion), no foot lock.
    """
    if unit is not None:
        blender = SeamBlender()
        poses = np.concatenate([blender(poses[k : k + unit]) for k in range(0, len(poses), unit)])
    return Placer(model.placement, model.cfg.fps, lock_feet=lock_feet)(poses, lead)


def lead_target(model: DanyModel, lead: np.ndarray) -> np.ndarray:
    """What a partner copying the lead exactly looks like: the lead's aligned-partner pose, placed."""
    return place(model, model.lead_as_partner(lead), lead, lock_feet=False)


def copy_lead(model: DanyModel, lead: np.ndarray) -> np.ndarray:
    """The lead copied on every unit (lambda = 1 done perfectly): the paper's lower bound.

    Its single-dancer metrics equal the raw lead's: the pose is only turned about
    the pelvis (kinetic and geometric features do not see that).
    """
    return lead_target(model, lead)


def mirror_lead(model: DanyModel, lead: np.ndarray) -> np.ndarray:
    """The lead's left/right mirror image about its own sagittal plane, turned and placed like a copy.

    Mirroring in the lead's heading frame (not the world's x) keeps the image facing
    the way the lead faces, so the placement turns it towards the lead like a copy.
    """
    poses = turn_root_motion(to_model(mirror(lead), model.cfg.fps), -model.placement.relative_heading)
    return place(model, poses, lead, lock_feet=False)


@dataclass
class NearestNeighbour:
    """Retrieval of real partner units from training pairs by the closest lead unit.

    Keys are the training leads' heading-normalised root-relative poses over every
    unit-long window (all frame offsets); values the partner's model frames (its own
    steps and turns) over the same window; the engine's placement stands them.
    """

    keys: np.ndarray  # (M, F * 72) canonical lead poses
    values: np.ndarray  # (M, F, 25, 3) partner model frames
    unit: int

    @classmethod
    def fit(cls, takes: Sequence[Take], unit: int) -> NearestNeighbour:
        """Index every `unit`-frame window (the model's cfg.unit_frames) of the pairs among `takes`.

        Solo takes are skipped.
        """
        keys, values = [], []
        for take in takes:
            if take.partner is None or len(take) < unit:
                continue
            canon = canonical_pose(take.lead.astype(np.float64)).reshape(len(take), -1)
            rel = to_model(take.partner.astype(np.float64), take.fps)
            for s in range(len(take) - unit + 1):
                keys.append(canon[s : s + unit].reshape(-1))
                values.append(rel[s : s + unit])
        if not keys:
            raise ValueError(
                "nearest-neighbour retrieval needs at least one training pair of one unit or more"
            )
        return cls(np.stack(keys).astype(np.float32), np.stack(values).astype(np.float32), unit)

    def __call__(self, model: DanyModel, lead: np.ndarray) -> np.ndarray:
        """The retrieved partner (T, 24, 3) for a lead, unit by unit, seams blended, placed."""
        u = self.unit
        n_units = -(-len(lead) // u)
        pad = n_units * u - len(lead)
        lead_p = np.concatenate([lead, np.repeat(lead[-1:], pad, axis=0)]) if pad else lead
        canon = canonical_pose(lead_p.astype(np.float64)).reshape(n_units, -1).astype(np.float32)
        key_sq = (self.keys**2).sum(1)
        # |q - k|^2 up to the query's own norm, which does not change the argmin
        nearest = np.argmin(key_sq[None] - 2.0 * canon @ self.keys.T, axis=1)
        poses = self.values[nearest].reshape(n_units * u, *self.values.shape[2:])
        return place(model, poses, lead_p, unit=u)[: len(lead)]


@torch.no_grad()
def used_codes(model: DanyModel, takes: Sequence[Take]) -> tuple[np.ndarray, np.ndarray]:
    """The codes (packed indices) each half uses on the dancers of these takes: what a random walk
    draws from. With residual codebooks most combinations of levels never occur in a dance, and
    drawing them would make poses no dancer takes."""
    used: list[set[int]] = [set(), set()]
    for idx in model.dancer_codes(takes):
        for half in (0, 1):
            used[half].update(idx[:, half].tolist())
    if not used[0] or not used[1]:
        raise ValueError("the random walk needs at least one training dancer of one unit or more")
    return np.array(sorted(used[0])), np.array(sorted(used[1]))


@torch.no_grad()
def random_walk(
    model: DanyModel,
    lead: np.ndarray,
    codes: tuple[np.ndarray, np.ndarray],
    *,
    seed: int = 0,
    stay: float = 0.5,
) -> np.ndarray:
    """Random codes decoded by the VQ-VAE, placed like the partner.

    Each unit keeps the previous unit's code (upper and lower body each on its own)
    with probability ``stay``, else draws one uniformly from that half's `codes`
    (`used_codes` of the training takes); so a code lasts 1 / (1 - stay) units on average.
    """
    u = model.cfg.unit_frames
    n_units = -(-len(lead) // u)
    rng = np.random.default_rng(seed)

    def draw() -> np.ndarray:
        return np.array([codes[half][rng.integers(0, len(codes[half]))] for half in (0, 1)])

    idx = np.empty((n_units, 2), dtype=np.int64)
    idx[0] = draw()
    for i in range(1, n_units):
        fresh = draw()
        idx[i] = np.where(rng.random(2) < stay, idx[i - 1], fresh)
    vectors = model.vqvae.codes(torch.from_numpy(idx)[None].to(model.device))
    poses = model.vqvae.decode(vectors)[0].cpu().numpy()
    pad = n_units * u - len(lead)
    lead_p = np.concatenate([lead, np.repeat(lead[-1:], pad, axis=0)]) if pad else lead
    return place(model, poses, lead_p)[: len(lead)]


# ---- ablations of the paper's Table 5 ---------------------------------------------------


class AblationEngine(StreamEngine):
    """The stream engine with one diffusion stage left out.

    ``without="dmtd"``: DPGD's pre-generated codes are the output (then snapped and
    decoded by `StreamEngine.step`), the paper's "first two stages".
    ``without="dpgd"``: DMTD starts from pure noise at the top timestep (strength 1),
    no pre-generation, the paper's "first and third stages".
    Older partner units stay fixed in both (window continuity), as in the full engine.
    """

    def __init__(self, model: DanyModel, controls: Controls | None = None, *, without: str, **kw) -> None:
        if without not in ("dmtd", "dpgd"):
            raise ValueError(f"without must be 'dmtd' or 'dpgd', got {without!r}")
        self.without = without
        super().__init__(model, controls, **kw)

    def _prefill(self, w: Window, ctl: Controls) -> torch.Tensor | None:
        return None if self.without == "dpgd" else super()._prefill(w, ctl)

    def _refine(self, w: Window, prefill: torch.Tensor | None, ctl: Controls, steps: int) -> torch.Tensor:
        return prefill if self.without == "dmtd" else super()._refine(w, prefill, ctl, steps)


def run_engine(
    engine: StreamEngine, lead: np.ndarray, music: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Partner (T, 24, 3) and aligned flags (T,) from any stream engine over a recorded lead."""
    partner, aligned, _ = offline.run_engine(engine, lead, music)
    return partner, aligned
