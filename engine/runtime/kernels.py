"""The stream engine's model calls, eager or as TorchScript graphs traced once per input shape.

A stream step calls four things of the model: DPGD, DMTD's denoiser (on condition
keys and values made once per unit; or the distilled DMTD's), the VQ-VAE encoder and
its decoder. At these
sizes (a window of 16 tokens, 128 channels) Python and operator dispatch cost more
than the arithmetic, so a traced, frozen graph of the same call runs 20-30 % faster.
A graph holds the weights it was traced with and the shapes it was traced for: it is
made the first time a shape comes (about 0.3 s with its first runs), cached by shape, and never used for
training. Graphs are made for full windows only, the steady state of a stream; its
first units, while the window fills, run eagerly. Outputs agree with the eager calls
to float rounding (about 1e-6).

TorchScript is deprecated upstream but present in the pinned torch; the alternatives
measured worse here: torch.compile needs a C++ compiler and about 30 s per shape
before the first unit, and a torch.export program runs slower than eager (2.7 against
2.1 ms for DMTD's denoiser). Where tracing fails, the call runs eagerly.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable

import torch
from torch import nn

from dany.engine.model.danymodel import DanyModel
from dany.engine.model.tokens import at_newest, newest_positions, unit_count

log = logging.getLogger(__name__)
PROFILED_RUNS = 3  # a new graph's first runs profile and optimise it (measured: 340, 20, 1.7 ms, then 1.3)

Memory = list[tuple[torch.Tensor, torch.Tensor]]


class _Call(nn.Module):
    """A function of tensors as a module holding the weights it uses (`owner`), for tracing."""

    def __init__(self, owner: nn.Module, fn: Callable[..., torch.Tensor]) -> None:
        super().__init__()
        self.owner, self.fn = owner, fn

    def forward(self, *tensors: torch.Tensor) -> torch.Tensor:
        return self.fn(*tensors)


class ShapeTraced:
    """`fn(*tensors)` (using the weights of `owner`), run as a frozen TorchScript graph traced for
    each new set of input shapes."""

    def __init__(self, owner: nn.Module, fn: Callable[..., torch.Tensor]) -> None:
        self.owner, self.fn = owner, fn
        self.graphs: dict[tuple, torch.jit.ScriptModule] = {}

    def __call__(self, *tensors: torch.Tensor) -> torch.Tensor:
        key = tuple((t.shape, t.dtype, t.device) for t in tensors)
        graph = self.graphs.get(key)
        if graph is None:
            graph = self.graphs[key] = self._trace(tensors)
        return graph(*tensors)

    def _trace(self, tensors: tuple[torch.Tensor, ...]) -> Callable[..., torch.Tensor]:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)  # shapes are the cache key
            warnings.simplefilter("ignore", DeprecationWarning)  # see the module's docstring
            try:
                traced = torch.jit.trace(_Call(self.owner, self.fn).eval(), tensors, check_trace=False)
                graph = torch.jit.freeze(traced)
                for _ in range(PROFILED_RUNS):  # TorchScript optimises a graph over its first runs
                    graph(*tensors)
                return graph
            except Exception as exc:  # a torch without TorchScript: the same call, eagerly
                log.warning("tracing failed (%s); running eagerly", exc)
                return self.fn


def _newest(tokens: torch.Tensor) -> list[int]:
    """Positions of the newest unit's two tokens in a window (B, 2N, C)."""
    return list(newest_positions(unit_count(tokens)))


class Kernels:
    """DPGD, DMTD's denoiser, the VQ-VAE encoder and decoder of a model: eager, or traced on full windows.

    The stream keeps only the newest unit's prediction (every older token is held, and inpainting
    puts it back), so DPGD and DMTD predict that unit's two tokens alone, every token still
    attended to, and give zeros at the held ones: the last block's queries, cross-attention and
    feed-forward run on 2 tokens of the window's 16 (the same predictions to float rounding).
    """

    def __init__(self, model: DanyModel, *, traced: bool) -> None:
        self.model, self.traced = model, traced
        self.window_units = model.cfg.window_units

        def denoiser(net: nn.Module):
            def call(x_t: torch.Tensor, t: torch.Tensor, *keys_values: torch.Tensor) -> torch.Tensor:
                pairs = list(zip(keys_values[::2], keys_values[1::2], strict=True))
                return at_newest(net(x_t, t, memory=pairs, only=_newest(x_t)), unit_count(x_t))

            return call

        def dpgd(
            x_t: torch.Tensor, t: torch.Tensor, selected: torch.Tensor, known: torch.Tensor
        ) -> torch.Tensor:
            return at_newest(model.dpgd(x_t, t, selected, known, only=_newest(x_t)), unit_count(x_t))

        self._eager = {
            "dpgd": dpgd,
            "dmtd": denoiser(model.dmtd.net),
            **({"guided": denoiser(model.guided.net)} if model.guided is not None else {}),
            "encode": model.vqvae.encode,
            "decode": model.vqvae.decode,
        }
        self._graphs = {k: ShapeTraced(model, fn) for k, fn in self._eager.items()} if traced else {}

    def _run(self, name: str, units: int, *tensors: torch.Tensor) -> torch.Tensor:
        fn = self._graphs[name] if self.traced and units == self.window_units else self._eager[name]
        return fn(*tensors)

    def dpgd(
        self, x_t: torch.Tensor, t: torch.Tensor, selected: torch.Tensor, known: torch.Tensor
    ) -> torch.Tensor:
        """DPGD's x0 prediction of the newest unit of x_t (B, 2N, C), zeros at the held tokens."""
        return self._run("dpgd", x_t.shape[1] // 2, x_t, t, selected, known)

    def dmtd(
        self, x_t: torch.Tensor, t: torch.Tensor, memory: Memory, *, guided: bool = False
    ) -> torch.Tensor:
        """DMTD's x0 prediction of the newest unit of x_t (P, 2N, C) under each row of `memory`
        (P V rows), zeros at the held tokens; `guided`: the distilled DMTD's (the model's `guided`)."""
        name = "guided" if guided else "dmtd"
        return self._run(name, x_t.shape[1] // 2, x_t, t, *(a for pair in memory for a in pair))

    def encode(self, poses: torch.Tensor) -> torch.Tensor:
        """Code indices (B, N, 2) of model frames (B, T, 25, 3)."""
        units = poses.shape[1] // self.model.cfg.unit_frames
        return self.model.vqvae.quantize(self._run("encode", units, poses))

    def decode(self, vectors: torch.Tensor) -> torch.Tensor:
        """Model frames (B, N*d, 25, 3) of code vectors (B, N, 2, C)."""
        return self._run("decode", vectors.shape[1], vectors)
