"""The optimiser steps of one model (:func:`adamw`) and of a batched ensemble.

A batched ensemble's parameters have a leading K axis (K members).

:func:`adamw` is torch's AdamW with its fused kernel (one kernel over every parameter) where
torch has one for the parameters' device, instead of torch's default loop over the parameters
(what that saves a step: ``benchmarks/bench_training.py``, its row with torch's default AdamW).
The arithmetic is the same AdamW; only the rounding of the fused kernel differs.

:class:`StackedAdamW` is that AdamW per member slice (its own learning rate and weight decay),
:func:`clip_member_grads` Lightning's gradient-norm clipping per member; both are elementwise
over members, so member k follows what training it alone would do.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch
from torch import Tensor
from torch.optim.adamw import adamw as adamw_update

#: the devices whose parameters torch's fused AdamW kernel takes
FUSED_DEVICES = ("cpu", "cuda")


def fusable(params: Sequence[Tensor]) -> bool:
    """Whether torch's fused AdamW kernel takes ``params`` (floating point, a fused device)."""
    return bool(params) and all(
        p.is_floating_point() and p.device.type in FUSED_DEVICES for p in params
    )


def adamw(params, lr: float, weight_decay: float) -> torch.optim.AdamW:
    """Torch's AdamW over ``params``, fused where :func:`fusable` (else torch's default)."""
    params = list(params)
    return torch.optim.AdamW(
        params, lr=lr, weight_decay=weight_decay, fused=True if fusable(params) else None
    )


class StackedAdamW:
    """AdamW (Loshchilov and Hutter; torch's defaults) on parameters with a leading K axis.

    Elementwise, so member k's slice follows :func:`adamw` on member k alone, with member k's
    learning rate and weight decay.

    Args:
        params: the stacked parameters, each (K, ...).
        lr: (K,) learning rates.
        weight_decay: (K,) decoupled weight decays.
    """

    def __init__(
        self,
        params: Sequence[Tensor],
        lr: Tensor,
        weight_decay: Tensor,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ):
        self.params = list(params)
        self.fused = fusable(self.params)  # the devices stay when members leave (keep)
        self.lr, self.weight_decay = lr.double(), weight_decay.double()
        self.betas, self.eps = betas, eps
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]
        #: steps per parameter: one without a gradient is skipped, as torch's AdamW does
        self.param_steps = [0] * len(self.params)

    @torch.no_grad()
    def step(self) -> None:
        """One AdamW step of every member from the parameters' ``.grad``.

        A parameter whose ``.grad`` is None (no loss term reached it, e.g. the latent DMP's
        networks at l_sub = 1) is left alone -- no decay, no step -- as torch's AdamW does; the
        bias corrections count each parameter's own steps. Members that share their learning
        rate and weight decay step in one call of torch's AdamW update (fused where
        :func:`fusable`, as :func:`adamw` of a member alone), on their slices when not all do.
        """
        live = [i for i, p in enumerate(self.params) if p.grad is not None]
        if not live:
            return
        for i in live:
            self.param_steps[i] += 1
        for rows, lr, wd in self._groups():
            part = functools.partial(_slices, rows=rows)
            copies = 1 if rows is None else len(rows)
            steps = [  # the update adds the step itself: it gets the count before this one
                torch.tensor(float(self.param_steps[i] - 1), device=self.params[i].device)
                for i in live
                for _ in range(copies)
            ]
            adamw_update(
                part([self.params[i] for i in live]),
                part([self.params[i].grad for i in live]),
                part([self.exp_avg[i] for i in live]),
                part([self.exp_avg_sq[i] for i in live]),
                [],
                steps,
                foreach=False,
                fused=self.fused,
                amsgrad=False,
                beta1=self.betas[0],
                beta2=self.betas[1],
                lr=lr,
                weight_decay=wd,
                eps=self.eps,
                maximize=False,
            )

    def _groups(self) -> list[tuple[list[int] | None, float, float]]:
        """(rows, learning rate, weight decay) of each group of members that share both.

        rows None: every member shares them.
        """
        pairs = list(zip(self.lr.tolist(), self.weight_decay.tolist()))
        groups: dict[tuple[float, float], list[int]] = {}
        for k, pair in enumerate(pairs):
            groups.setdefault(pair, []).append(k)
        if len(groups) == 1:
            ((lr, wd),) = groups
            return [(None, lr, wd)]
        return [(rows, lr, wd) for (lr, wd), rows in groups.items()]

    @torch.no_grad()
    def keep(self, rows: Sequence[int], params: Sequence[Tensor]) -> None:
        """Keep only the members at positions ``rows``: ``params`` are their stacked parameters.

        The moments, learning rates and weight decays keep the same rows; the per-parameter
        step counts (shared by the members) stay.
        """
        idx = torch.tensor(list(rows), dtype=torch.long)
        if len(params) != len(self.params):
            raise ValueError(f"keep: {len(params)} parameters for {len(self.params)}")
        self.params = list(params)
        self.exp_avg = [m[idx] for m in self.exp_avg]
        self.exp_avg_sq = [v[idx] for v in self.exp_avg_sq]
        self.lr, self.weight_decay = self.lr[idx], self.weight_decay[idx]

    def zero_grad(self) -> None:
        """Drop the gradients (set to None, as torch's optimisers do by default)."""
        for p in self.params:
            p.grad = None


def _slices(tensors: list[Tensor], rows: list[int] | None) -> list[Tensor]:
    """``tensors`` (each (K, ...)) whole when ``rows`` is None, else each one's member slices."""
    return tensors if rows is None else [t[k] for t in tensors for k in rows]


def clip_member_grads(params: Sequence[Tensor], max_norm: Tensor) -> Tensor:
    """Scale each member's gradients to a total 2-norm of at most ``max_norm[k]``.

    What ``torch.nn.utils.clip_grad_norm_`` does to one model (Lightning's gradient clipping),
    per member. Returns the (K,) norms before clipping.
    """
    grads = [p.grad for p in params if p.grad is not None]
    sq = torch.stack([g.flatten(1).pow(2).sum(1) for g in grads]).sum(0)  # (K,)
    norms = sq.sqrt()
    coef = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(coef.view((-1,) + (1,) * (g.dim() - 1)).to(g.dtype))
    return norms
