"""The whole DanY model: VQ-VAE, DPGD, DMTD, their statistics and the partner placement.

One checkpoint file holds it all with its config; loading rebuilds it from the config.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from dany.engine.checkpoint import load_checkpoint, load_state, save_checkpoint
from dany.engine.config import ConfigError, from_dict, to_dict
from dany.engine.errors import CheckpointError
from dany.engine.model.denoiser import PAPER_DENOISER, DenoiserConfig
from dany.engine.model.dmtd import DMTD
from dany.engine.model.dpgd import DPGD
from dany.engine.model.tokens import from_tokens, to_tokens
from dany.engine.model.vqvae import PAPER_VQVAE, PoseVQVAE, VQVAEConfig
from dany.engine.motion.placement import Placement
from dany.engine.motion.pose import to_model, turn_root_motion
from dany.engine.motion.skeleton import mirror
from dany.engine.motion.spacing import Spacing
from dany.engine.motion.take import Take
from dany.engine.music.layout import MUSIC_DIM

KIND = "dany"
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "models" / "default.pt"


@dataclass(frozen=True)
class ModelConfig:
    fps: float = 30.0
    window_units: int = 8  # N': units per diffusion window (the stream's sliding window)
    vqvae: VQVAEConfig = field(default_factory=VQVAEConfig)
    denoiser: DenoiserConfig = field(default_factory=DenoiserConfig)
    music_dim: int = MUSIC_DIM
    gamma: float = 0.1  # DPGD nearest-code weight
    tau: float = 2.0  # DMTD partner-term weight
    align: str = "same"  # aligned units copy the lead "same" or its left/right "mirror" image
    # (alpha, chi) that a guidance-distilled DMTD (`DanyModel.guided`) learnt to compose in one pass;
    # None: the model has none, and guidance always runs DMTD's condition variants
    distilled: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.align not in ("same", "mirror"):
            raise ValueError(f"align must be 'same' or 'mirror', got {self.align!r}")
        if self.window_units < 2:
            raise ValueError("window_units must be at least 2")
        if self.distilled is not None and len(self.distilled) != 2:
            raise ValueError(f"distilled must be (alpha, chi), got {self.distilled!r}")

    @property
    def unit_frames(self) -> int:
        return self.vqvae.downsample

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        data = dict(data)
        if "vqvae" in data:
            # models saved before residual quantisation had one codebook per half
            data["vqvae"] = from_dict(VQVAEConfig, {"levels": 1, **data["vqvae"]})
        if "denoiser" in data:
            data["denoiser"] = from_dict(DenoiserConfig, data["denoiser"])
        return from_dict(cls, data)


PAPER_CONFIG = ModelConfig(window_units=32, vqvae=PAPER_VQVAE, denoiser=PAPER_DENOISER)


class DanyModel(nn.Module):
    def __init__(self, cfg: ModelConfig, placement: Placement | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.placement = placement or Placement()
        self.held_out: list[str] | None = None  # takes kept out of training, when known
        c = cfg.vqvae.code_dim
        self.vqvae = PoseVQVAE(cfg.vqvae)
        self.dpgd = DPGD(cfg.denoiser, code_dim=c, window_units=cfg.window_units)
        dmtd = dict(
            code_dim=c, window_units=cfg.window_units, music_dim=cfg.music_dim, unit_frames=cfg.unit_frames
        )
        self.dmtd = DMTD(cfg.denoiser, **dmtd)
        # DMTD distilled (docs/design.md, "Guidance in one pass"): given both conditions, it predicts
        # what DMTD's variants composed at cfg.distilled's alpha and chi predict, in one row, not three
        self.guided = DMTD(cfg.denoiser, **dmtd) if cfg.distilled is not None else None
        # Diffusion runs on codes scaled per half (mean vector, one std), which keeps nearest-code
        # geometry; music features are standardised per dimension.
        self.register_buffer("code_mean", torch.zeros(2, c))
        self.register_buffer("code_std", torch.ones(2))
        self.register_buffer("music_mean", torch.zeros(cfg.music_dim))
        self.register_buffer("music_std", torch.ones(cfg.music_dim))

    def distilled_for(self, alpha: float, chi: float) -> bool:
        """Whether `guided` composes guidance at this alpha and chi (the ones it was distilled at)."""
        return self.guided is not None and (float(alpha), float(chi)) == tuple(map(float, self.cfg.distilled))

    def without_student(self) -> DanyModel:
        """A copy of this model without its distilled DMTD (`guided`): what a model trained to DMTD holds."""
        plain = DanyModel(dataclasses.replace(self.cfg, distilled=None), self.placement)
        plain.load_state_dict({k: v for k, v in self.state_dict().items() if not k.startswith("guided.")})
        return plain.eval()

    @property
    def device(self) -> torch.device:
        """Where the weights are: every tensor the model is given must be there too."""
        return self.code_mean.device

    # ---- codes <-> diffusion tokens -------------------------------------------------------
    def tokens(self, vectors: torch.Tensor) -> torch.Tensor:
        """Code vectors (B, N, 2, C) -> normalised tokens (B, 2N, C), upper units first."""
        return to_tokens((vectors - self.code_mean) / self.code_std[:, None])

    def vectors(self, tokens: torch.Tensor) -> torch.Tensor:
        """Normalised tokens (B, 2N, C) -> code vectors (B, N, 2, C)."""
        return from_tokens(tokens) * self.code_std[:, None] + self.code_mean

    @torch.no_grad()
    def snap(self, tokens: torch.Tensor) -> torch.Tensor:
        """Tokens (B, 2N, C) moved to their nearest codes (residual level by level)."""
        return self.tokens(self.vqvae.codes(self.vqvae.quantize(self.vectors(tokens))))

    def music_units(self, music: torch.Tensor) -> torch.Tensor:
        """Per-frame features (B, T, D) -> standardised per-unit blocks (B, N, F, D)."""
        b, t, d = music.shape
        z = (music - self.music_mean) / self.music_std
        return z.reshape(b, t // self.cfg.unit_frames, self.cfg.unit_frames, d)

    # ---- poses <-> codes ------------------------------------------------------------------
    def lead_as_partner(self, lead_world: np.ndarray) -> np.ndarray:
        """The lead's model frames (mirrored if so aligned) the way an aligned partner copies them.

        The body moves as the lead's does in its own heading frame; the travel is the
        lead's travel in the world, seen from a partner turned by the relative heading.
        """
        joints = mirror(lead_world) if self.cfg.align == "mirror" else lead_world
        return turn_root_motion(to_model(joints, self.cfg.fps), -self.placement.relative_heading)

    @torch.no_grad()
    def encode(self, poses: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Model frames (B, T, 25, 3) -> code indices (B, N, 2), on the model's device."""
        x = torch.as_tensor(poses, dtype=torch.float32, device=self.device)
        return self.vqvae.quantize(self.vqvae.encode(x))

    def dancer_codes(self, takes: Sequence[Take]) -> list[torch.Tensor]:
        """Code indices (N, 2) of every dancer (lead, partner) of these takes, cut to whole units."""
        d = self.cfg.unit_frames
        out = []
        for take in takes:
            for joints in (take.lead, take.partner):
                n = 0 if joints is None else len(joints) // d * d
                if n:
                    out.append(self.encode(to_model(joints[:n], take.fps)[None])[0])
        return out

    # ---- checkpoints ----------------------------------------------------------------------
    def payload(self) -> dict[str, Any]:
        return {
            "config": _plain(self.cfg),
            "placement": dataclasses.asdict(self.placement),
            "state": self.state_dict(),
        }

    def save(self, path: str | Path, **extra: Any) -> None:
        save_checkpoint(path, KIND, {**self.payload(), **extra})

    @classmethod
    def from_payload(cls, data: dict[str, Any], path: str | Path) -> DanyModel:
        try:
            cfg = ModelConfig.from_dict(data["config"])
            placement = _placement(data.get("placement", {}))
        except (ConfigError, ValueError, KeyError, TypeError) as exc:
            raise CheckpointError(f"{path}: config does not fit this version of dany ({exc})") from exc
        model = cls(cfg, placement)
        load_state(model, data["state"], path)
        held_out = data.get("held_out")
        model.held_out = [str(h) for h in held_out] if held_out is not None else None
        return model.eval()

    @classmethod
    def load(cls, path: str | Path | None = None, kind: str | None = KIND) -> DanyModel:
        """Load a model file (the shipped default when path is None)."""
        path = Path(path) if path is not None else DEFAULT_MODEL
        if not path.exists() and path == DEFAULT_MODEL:
            raise CheckpointError(f"{path}: the default model is missing; train one with `dany train all`")
        return cls.from_payload(load_checkpoint(path, kind), path)


def _placement(data: dict[str, Any]) -> Placement:
    """The Placement of a payload; models saved before the spacing regression have none."""
    data = dict(data)
    spacing = data.pop("spacing", None)
    return from_dict(Placement, {**data, "spacing": from_dict(Spacing, spacing) if spacing else None})


def _plain(cfg: ModelConfig) -> dict[str, Any]:
    return to_dict(cfg)
