"""3D Pose Collection: a VQ-VAE over 8-frame pose units with upper- and lower-body codebooks.

Convolutions are causal: the code of unit k depends on frames up to the end of
unit k, and decoded frames of unit k on codes up to k. So a stream encodes and
decodes unit by unit exactly as offline does.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from dany.engine.motion.pose import MODEL_ROWS, ROOT_MOTION
from dany.engine.motion.skeleton import FEET, LOWER_BODY, PELVIS, UPPER_BODY


@dataclass(frozen=True)
class VQVAEConfig:
    codebook_size: int = 128  # K per codebook: few enough that a few minutes of dance use most of them
    levels: int = 3  # residual quantisation: each further codebook quantises what the ones before left
    code_dim: int = 64  # C
    hidden: int = 128
    res_blocks: int = 2  # dilated residual blocks per scale
    downsample: int = 8  # d: frames per code unit (a power of two)
    commitment: float = 0.1  # delta
    velocity_weight: float = 1.0
    acceleration_weight: float = 1.0
    # L1 on the feet's height above the floor (pelvis height plus the foot joints' height under it)
    # and on its velocity: the lifts that make a step (docs/design.md, The VQ-VAE, "A feet term").
    # 0: off, the paper's loss; 2 since the default model of 2026-12-24
    foot_weight: float = 2.0
    dead_code_after: int = 50  # steps without use before a code is re-seeded
    ema_decay: float = 0.99  # codebook update by moving averages; 0: by the codebook loss

    def __post_init__(self) -> None:
        d = self.downsample
        if d < 1 or d & (d - 1):
            raise ValueError(f"downsample must be a power of two, got {d}")
        if self.codebook_size < 2 or self.code_dim < 1:
            raise ValueError("codebook_size must be >= 2 and code_dim >= 1")
        if self.levels < 1:
            raise ValueError(f"levels must be at least 1, got {self.levels}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must lie in [0, 1), got {self.ema_decay}")

    @property
    def code_count(self) -> int:
        """Distinct codes of one half: a code index packs one index per level, base K."""
        return self.codebook_size**self.levels


PAPER_VQVAE = VQVAEConfig(
    codebook_size=512, levels=1, code_dim=512, hidden=512, res_blocks=3, foot_weight=0.0
)


class TimeConv(nn.Conv1d):
    """A Conv1d over time on channel-last sequences (B, T, C_in) -> (B, T', C_out), as one matrix
    product over its stacked taps.

    The parameters are a plain Conv1d's (the checkpoint's layout), held tap-major in memory so
    the product's matrix is a view. On a CPU at these sizes one product costs a fraction of
    PyTorch's convolution, most of all for a batch of sequences (a troupe): 2-4x.
    Without `causal`: no padding, and the kernel is the stride (non-overlapping windows) or 1.
    """

    def __init__(
        self, c_in: int, c_out: int, kernel: int, *, stride: int = 1, dilation: int = 1, causal: bool
    ):
        super().__init__(c_in, c_out, kernel, stride=stride, dilation=dilation)
        if not causal and kernel not in (1, stride):
            raise ValueError("a non-causal TimeConv has kernel 1 or kernel == stride")
        self.causal = causal
        self.weight = nn.Parameter(self.weight.detach().transpose(1, 2).contiguous().transpose(1, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k, d = self.kernel_size[0], self.dilation[0]
        weight = self.weight.transpose(1, 2).flatten(1)  # (C_out, k C_in), tap-major
        if not self.causal:  # windows of k frames, side by side
            b, t, c = x.shape
            return F.linear(x.reshape(b, t // k, k * c), weight, self.bias)
        if k > 1:  # output t sees inputs t - (k-1) d .. t
            t = x.shape[1]
            x = F.pad(x, (0, 0, (k - 1) * d, 0))
            x = torch.cat([x[:, j * d : j * d + t] for j in range(k)], dim=-1)
        return F.linear(x, weight, self.bias)


def causal_conv(c_in: int, c_out: int, kernel: int, dilation: int = 1) -> TimeConv:
    """A conv whose output t sees inputs <= t only."""
    return TimeConv(c_in, c_out, kernel, dilation=dilation, causal=True)


def pointwise(c_in: int, c_out: int) -> TimeConv:
    return TimeConv(c_in, c_out, 1, causal=False)


class Upsample(nn.Module):
    """Each step of a channel-last sequence (B, T, C) repeated `factor` times (nearest)."""

    def __init__(self, factor: int) -> None:
        super().__init__()
        self.factor = factor

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.repeat_interleave(self.factor, dim=1)


class ResBlock(nn.Module):
    def __init__(self, channels: int, dilation: int) -> None:
        super().__init__()
        self.conv1 = causal_conv(channels, channels, 3, dilation=dilation)
        self.conv2 = pointwise(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv2(F.relu(self.conv1(F.relu(x))))


def _res_stack(channels: int, blocks: int) -> list[nn.Module]:
    return [ResBlock(channels, 3**i) for i in range(blocks)]


class Encoder(nn.Module):
    def __init__(self, in_dim: int, cfg: VQVAEConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = [causal_conv(in_dim, cfg.hidden, 3)]
        for _ in range(cfg.downsample.bit_length() - 1):
            # kernel 2, stride 2: each output summarises two inputs of the same unit
            layers += [
                TimeConv(cfg.hidden, cfg.hidden, 2, stride=2, causal=False),
                *_res_stack(cfg.hidden, cfg.res_blocks),
            ]
        layers += [nn.ReLU(), pointwise(cfg.hidden, cfg.code_dim)]
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, T, D) -> (B, T/d, C)
        return self.net(x)


class Decoder(nn.Module):
    def __init__(self, out_dim: int, cfg: VQVAEConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = [pointwise(cfg.code_dim, cfg.hidden)]
        for _ in range(cfg.downsample.bit_length() - 1):
            layers += [
                *_res_stack(cfg.hidden, cfg.res_blocks),
                Upsample(2),
                causal_conv(cfg.hidden, cfg.hidden, 2),
            ]
        layers += [nn.ReLU(), causal_conv(cfg.hidden, out_dim, 3)]
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:  # (B, N, C) -> (B, N*d, D)
        return self.net(z)


class Codebook(nn.Module):
    """Nearest-code quantisation, straight-through gradients, dead codes re-seeded from the batch.

    With ema_decay > 0 the codes follow moving averages of the latents assigned to them
    (van den Oord et al.), which tracks the encoder faster than the codebook loss does.
    """

    def __init__(self, size: int, dim: int, dead_after: int, ema_decay: float = 0.0) -> None:
        super().__init__()
        self.embedding = nn.Parameter(torch.randn(size, dim) * 0.1, requires_grad=ema_decay == 0)
        self.register_buffer("idle", torch.zeros(size, dtype=torch.long))
        self.register_buffer("seeded", torch.zeros((), dtype=torch.bool))
        self.register_buffer("ema_count", torch.ones(size))
        self.register_buffer("ema_sum", torch.zeros(size, dim))
        self.dead_after = dead_after
        self.ema_decay = ema_decay

    def indices(self, z: torch.Tensor) -> torch.Tensor:  # (..., C) -> (...)
        flat = z.reshape(-1, z.shape[-1])
        dist = (
            flat.pow(2).sum(1, keepdim=True)
            - 2 * flat @ self.embedding.t()
            + self.embedding.pow(2).sum(1)[None]
        )
        return dist.argmin(1).reshape(z.shape[:-1])

    def lookup(self, idx: torch.Tensor) -> torch.Tensor:
        return F.embedding(idx, self.embedding)

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """z (B, N, C) -> quantised (straight-through), indices, and the code vectors."""
        if self.training and not self.seeded:
            self._seed(z.detach())
        idx = self.indices(z)
        if self.training and self.ema_decay > 0:
            self._ema(z.detach(), idx)
        q = self.lookup(idx)
        if self.training:
            self._revive(z.detach(), idx)
        return z + (q - z).detach(), idx, q

    @torch.no_grad()
    def _ema(self, z: torch.Tensor, idx: torch.Tensor) -> None:
        flat = z.reshape(-1, z.shape[-1])
        onehot = F.one_hot(idx.reshape(-1), len(self.embedding)).type_as(flat)
        d = self.ema_decay
        self.ema_count.mul_(d).add_(onehot.sum(0), alpha=1 - d)
        self.ema_sum.mul_(d).add_(onehot.t() @ flat, alpha=1 - d)
        n = self.ema_count.sum()
        count = (self.ema_count + 1e-5) / (n + len(self.embedding) * 1e-5) * n  # Laplace smoothing
        self.embedding.data.copy_(self.ema_sum / count[:, None])

    @torch.no_grad()
    def _seed(self, z: torch.Tensor) -> None:
        # Every code starts at a latent of the first batch, so none starts out of reach.
        flat = z.reshape(-1, z.shape[-1])
        pick = torch.randint(0, len(flat), (len(self.embedding),), device=z.device)
        self.embedding.data.copy_(flat[pick] + 0.01 * torch.randn_like(flat[pick]))
        self.ema_sum.copy_(self.embedding.data)
        self.ema_count.fill_(1.0)
        self.seeded.fill_(True)

    @torch.no_grad()
    def _revive(self, z: torch.Tensor, idx: torch.Tensor) -> None:
        used = torch.zeros_like(self.idle, dtype=torch.bool)
        used[idx.reshape(-1)] = True
        self.idle.add_(1).masked_fill_(used, 0)
        dead = (self.idle > self.dead_after).nonzero().squeeze(1)
        if len(dead):
            flat = z.reshape(-1, z.shape[-1])
            pick = torch.randint(0, len(flat), (len(dead),), device=z.device)
            self.embedding.data[dead] = flat[pick] + 0.01 * torch.randn_like(flat[pick])
            self.ema_sum[dead] = self.embedding.data[dead]
            self.ema_count[dead] = 1.0
            self.idle[dead] = 0


def _codebook(cfg: VQVAEConfig) -> Codebook:
    return Codebook(cfg.codebook_size, cfg.code_dim, cfg.dead_code_after, cfg.ema_decay)


class HalfVQVAE(nn.Module):
    def __init__(self, joints: tuple[int, ...], cfg: VQVAEConfig) -> None:
        super().__init__()
        self.joints = list(joints)
        dim = 3 * len(joints)
        self.encoder = Encoder(dim, cfg)
        self.decoder = Decoder(dim, cfg)
        self.codebook = _codebook(cfg)  # the first level (the only one of a single-codebook model)
        self.residuals = nn.ModuleList(_codebook(cfg) for _ in range(cfg.levels - 1))
        self.size = cfg.codebook_size

    @property
    def books(self) -> list[Codebook]:
        return [self.codebook, *self.residuals]

    def indices(self, z: torch.Tensor) -> torch.Tensor:
        """Packed code indices (...) of latents (..., C), nearest code level by level."""
        levels, rest = [], z
        for book in self.books:
            idx = book.indices(rest)
            rest = rest - book.lookup(idx)
            levels.append(idx)
        return self.pack(levels)

    def pack(self, levels: list[torch.Tensor]) -> torch.Tensor:
        """One index per position from each level's: level l's index times K**l, summed."""
        return sum(idx * self.size**level for level, idx in enumerate(levels))

    def levels_of(self, packed: torch.Tensor) -> list[torch.Tensor]:
        """Each level's index of packed indices (the inverse of `pack`)."""
        return [packed // self.size**level % self.size for level in range(len(self.books))]

    def lookup(self, packed: torch.Tensor) -> torch.Tensor:
        """Code vectors (..., C): the sum of each level's code."""
        return sum(book.lookup(idx) for book, idx in zip(self.books, self.levels_of(packed), strict=True))

    def quantize_for_training(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Quantisation of z (B, N, C) that trains the codebooks: straight-through output, packed
        indices, code vectors."""
        levels, codes, rest = [], [], z
        for book in self.books:
            _, idx, q = book(rest)
            rest = rest - q.detach()
            levels.append(idx)
            codes.append(q)
        total = sum(codes)
        return z + (total - z).detach(), self.pack(levels), total


class PoseVQVAE(nn.Module):
    """Two half-body VQ-VAEs; model frames (B, T, 25, 3) <-> codes (B, N, 2) indices or (B, N, 2, C) vectors.

    The lower half carries the root motion row with the legs: steps and travel are one thing.
    """

    def __init__(self, cfg: VQVAEConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.upper = HalfVQVAE(UPPER_BODY, cfg)
        self.lower = HalfVQVAE((*LOWER_BODY, ROOT_MOTION), cfg)

    @property
    def halves(self) -> tuple[HalfVQVAE, HalfVQVAE]:
        return self.upper, self.lower

    def encode(self, poses: torch.Tensor) -> torch.Tensor:
        """Continuous latents (B, N, 2, C) before quantisation; T must be a multiple of d."""
        if poses.shape[1] % self.cfg.downsample:
            raise ValueError(f"{poses.shape[1]} frames is not a multiple of {self.cfg.downsample}")
        return torch.stack([h.encoder(poses[:, :, h.joints].flatten(2)) for h in self.halves], dim=2)

    def quantize(self, latents: torch.Tensor) -> torch.Tensor:
        """Nearest-code indices (B, N, 2) of latents (B, N, 2, C), residual level by level."""
        return torch.stack([h.indices(latents[:, :, i]) for i, h in enumerate(self.halves)], dim=2)

    def codes(self, indices: torch.Tensor) -> torch.Tensor:
        """Code vectors (B, N, 2, C) of indices (B, N, 2)."""
        return torch.stack([h.lookup(indices[:, :, i]) for i, h in enumerate(self.halves)], dim=2)

    def decode(self, vectors: torch.Tensor) -> torch.Tensor:
        """Model frames (B, N*d, 25, 3) from code vectors (B, N, 2, C)."""
        b, n = vectors.shape[:2]
        out = vectors.new_zeros(b, n * self.cfg.downsample, MODEL_ROWS, 3)
        for i, h in enumerate(self.halves):
            out[:, :, h.joints] = h.decoder(vectors[:, :, i]).unflatten(2, (len(h.joints), 3))
        return out

    def forward(self, poses: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Reconstruction and losses for training (paper eq. 2)."""
        lat = self.encode(poses)
        quant, idx, q = [], [], []
        for i, h in enumerate(self.halves):
            st, ix, qv = h.quantize_for_training(lat[:, :, i])
            quant.append(st)
            idx.append(ix)
            q.append(qv)
        quant_t, q_t = torch.stack(quant, 2), torch.stack(q, 2)
        recon = self.decode(quant_t)
        losses = reconstruction_losses(recon, poses, self.cfg)
        losses["codebook"] = F.mse_loss(q_t, lat.detach())
        losses["commitment"] = F.mse_loss(lat, q_t.detach())
        losses["total"] = (
            losses["position"]
            + self.cfg.velocity_weight * losses["velocity"]
            + self.cfg.acceleration_weight * losses["acceleration"]
            + self.cfg.foot_weight * losses["feet"]
            + (losses["codebook"] if self.cfg.ema_decay == 0 else 0.0)
            + self.cfg.commitment * losses["commitment"]
        )
        losses["indices"] = torch.stack(idx, 2)
        return recon, losses


def reconstruction_losses(
    recon: torch.Tensor, target: torch.Tensor, cfg: VQVAEConfig
) -> dict[str, torch.Tensor]:
    """L1 on positions, velocities and accelerations (per frame differences), and on the feet's
    height above the floor and its velocity."""
    vel_r, vel_t = recon.diff(dim=1), target.diff(dim=1)
    feet_r, feet_t = foot_heights(recon), foot_heights(target)
    return {
        "position": F.l1_loss(recon, target),
        "velocity": F.l1_loss(vel_r, vel_t),
        "acceleration": F.l1_loss(vel_r.diff(dim=1), vel_t.diff(dim=1)),
        "feet": F.l1_loss(feet_r, feet_t) + F.l1_loss(feet_r.diff(dim=1), feet_t.diff(dim=1)),
    }


def foot_heights(frames: torch.Tensor) -> torch.Tensor:
    """The foot joints' heights above the floor (B, T, 4) of model frames (B, T, 25, 3): the pelvis
    row keeps the pelvis height, the others are relative to it."""
    return frames[:, :, list(FEET), 1] + frames[:, :, PELVIS : PELVIS + 1, 1]
