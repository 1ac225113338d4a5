"""The one batch contract between the data module and every model.

A :class:`Batch` holds B subsequences of length L = l_sub cut from demonstrations of T steps and
D dims, all in the *normalised* space (per-joint zero mean). Lightning moves dataclasses between
devices field by field, so a Batch goes to the GPU as it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class Batch:
    """B subsequences with everything a latent-DMP model needs.

    Attributes:
        x: (B, L, D) the subsequence x_{t0} .. x_{t0+L-1}.
        t: (B, L) int64 absolute step indices t0 .. t0+L-1 in the demonstration (the DMP basis
            functions are indexed by absolute time, eq. 3).
        x_start: (B, D) the demonstration's first frame x_1 (start).
        x_goal: (B, D) the demonstration's final frame x_n (goal).
        demo: (B, T, D) the whole demonstration x_1 .. x_n (MLP_w reads it, eq. 22).
        demo_index: (B,) int64 index of the demonstration in the data set.
        label: (B,) int64 index of the movement type in ``Demonstrations.classes``.
        table: optional (N, T, D) every demonstration of the data set, indexed by
            ``demo_index``; where it is given, the models compute per-demonstration quantities
            (MLP_w) on the table and index them, instead of deduplicating ``demo`` with
            ``torch.unique`` (a data-dependent shape: the batched ensembles of ``torch.func.vmap``
            need this path).
    """

    x: Tensor
    t: Tensor
    x_start: Tensor
    x_goal: Tensor
    demo: Tensor
    demo_index: Tensor
    label: Tensor
    table: Tensor | None = None

    def __len__(self) -> int:
        return self.x.shape[0]

    def to(self, device: torch.device | str) -> Batch:
        """The batch with every tensor on ``device``."""
        return Batch(**{k: None if v is None else v.to(device) for k, v in self.__dict__.items()})

    @property
    def l_sub(self) -> int:
        """L, the subsequence length."""
        return self.x.shape[1]

    @classmethod
    def whole(cls, demos: Tensor, labels: Tensor | None = None) -> Batch:
        """A batch whose subsequences are the whole demonstrations (N, T, D) (evaluation)."""
        n, t, _ = demos.shape
        steps = torch.arange(t, device=demos.device).expand(n, t)
        return cls(
            x=demos,
            t=steps,
            x_start=demos[:, 0],
            x_goal=demos[:, -1],
            demo=demos,
            demo_index=torch.arange(n, device=demos.device),
            label=torch.zeros(n, dtype=torch.long, device=demos.device)
            if labels is None
            else labels,
        )
