"""Settling: a rollout extended past its nominal end until the latent velocity has died down."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from vaedmp.errors import ConfigError

if TYPE_CHECKING:  # torch stays out of the CLI's fast path
    from torch import Tensor


def check_settle(tol: float, max_extra_steps: int | None) -> None:
    """Settling needs a positive tolerance and a non-negative (or None) cap (ConfigError)."""
    if not tol > 0:
        raise ConfigError("settle_tol", tol, "a positive latent speed")
    if max_extra_steps is not None and (
        int(max_extra_steps) != max_extra_steps or int(max_extra_steps) < 0
    ):
        raise ConfigError("settle_max_steps", max_extra_steps, "a non-negative number of steps")


def settle_cap(n_steps: int, max_extra_steps: int | None) -> int:
    """The number of extra steps a settled rollout may take: 2 (n_steps - 1) by default."""
    return 2 * (int(n_steps) - 1) if max_extra_steps is None else int(max_extra_steps)


def cut_settled(
    z: Tensor, n_steps: int, dt: float, *, tol: float = 1e-2, max_extra_steps: int | None = None
) -> tuple[Tensor, dict[str, Any]]:
    """Cut an extended rollout where its latent velocity has settled.

    ``z`` is a rollout of ``n_steps + settle_cap(n_steps, max_extra_steps)`` steps whose first
    ``n_steps`` equal the plain rollout (the basis is read at absolute steps and fades out after
    the nominal end). It is cut at the first step t >= n_steps - 1 from which on the latent speed
    ||z_t - z_{t-1}|| / dt (the model's dt: latent units per nominal movement duration) stays
    below ``tol`` for every row (within the computed steps). If it never does, the whole
    extended rollout is kept and ``settled`` is False. With the default cap the movement lasts
    at most three times its nominal duration.

    Args:
        z: (N, n_steps + cap, Z) the extended latent rollout.
        n_steps: the nominal number of steps.
        dt: the model's time step.
        tol: the latent speed below which the rollout counts as settled.
        max_extra_steps: the cap the rollout was extended by (None: the default).

    Returns:
        z (N, n_steps + extra, Z) and {"steps", "extra_steps", "settled", "final_speed", "tol",
        "max_extra_steps"}.
    """
    import torch

    check_settle(tol, max_extra_steps)
    n = int(n_steps)
    cap = settle_cap(n, max_extra_steps)
    speed = (z[:, 1:] - z[:, :-1]).norm(dim=-1).amax(0) / float(dt)  # (n + cap - 1,)
    ok = speed < tol  # ok[s - 1]: the step s -> s is slow
    # suffix[s - 1]: every step from s on is slow
    suffix = torch.flip(torch.cumprod(torch.flip(ok, [0]).to(torch.int64), 0), [0]).bool()
    later = suffix[n - 2 :] if n >= 2 else suffix  # steps n - 1 .. n + cap - 1
    hit = torch.nonzero(later).flatten()
    settled = bool(hit.numel())
    end = (n - 1 + int(hit[0])) if settled else n + cap - 1  # the last step kept
    info = {
        "steps": int(end + 1),
        "extra_steps": int(end + 1 - n),
        "settled": settled,
        "final_speed": float(speed[end - 1]) if end >= 1 else 0.0,
        "tol": float(tol),
        "max_extra_steps": int(cap),
    }
    return z[:, : end + 1], info
