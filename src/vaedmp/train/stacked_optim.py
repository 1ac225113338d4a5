"""The optimiser step of a batched ensemble: parameters with a leading K axis (K members).

:class:`StackedAdamW` is torch's AdamW per member slice (its own learning rate and weight
decay), :func:`clip_member_grads` Lightning's gradient-norm clipping per member; both are
elementwise over members, so member k follows what training it alone would do.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor


class StackedAdamW:
    """AdamW (Loshchilov and Hutter; torch's defaults) on parameters with a leading K axis.

    Elementwise, so member k's slice follows exactly torch.optim.AdamW on member k alone,
    with member k's learning rate and weight decay.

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
        bias corrections count each parameter's own steps.
        """
        b1, b2 = self.betas
        for i, (p, m, v) in enumerate(zip(self.params, self.exp_avg, self.exp_avg_sq)):
            g = p.grad
            if g is None:
                continue
            self.param_steps[i] += 1
            n = self.param_steps[i]
            bc1, bc2_sqrt = 1 - b1**n, math.sqrt(1 - b2**n)
            shape = (-1,) + (1,) * (p.dim() - 1)
            decay = (1 - self.lr * self.weight_decay).to(p.dtype).view(shape)
            step_size = (self.lr / bc1).to(p.dtype).view(shape)
            p.mul_(decay)
            m.lerp_(g, 1 - b1)
            v.mul_(b2).addcmul_(g, g, value=1 - b2)
            denom = (v.sqrt() / bc2_sqrt).add_(self.eps)
            p.sub_(m / denom * step_size)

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
