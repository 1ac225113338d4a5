"""New movements sampled around the demonstrations in latent space."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from vaedmp.errors import ConfigError
from vaedmp.generalize.common import GeneratedMovement, latent_state, require_dynamics

if TYPE_CHECKING:  # torch stays out of the CLI's fast path
    from torch import Tensor

    from vaedmp.data.demos import Demonstrations
    from vaedmp.models.base import MovementModel, Rollout


def sample_latent(
    model: MovementModel,
    demos: Tensor,
    n: int,
    *,
    sigma: float = 0.1,
    seed: int = 0,
    n_steps: int | None = None,
) -> tuple[Rollout, dict[str, Tensor]]:
    """New movements sampled around the demonstrations in latent space.

    Each sample picks two demonstrations i, j and a mixing weight lam ~ U(0, 1): start state from
    i, weights and goal the convex combination (1 - lam) (w_i, g_i) + lam (w_j, g_j), and the goal
    perturbed by N(0, sigma^2 I) -- a small step inside the N(0, I) prior of the latent space.

    Args:
        model: a trained model with dynamics.
        demos: (N, T, D) normalised demonstrations.
        n: number of samples S.
        sigma: standard deviation of the goal perturbation (latent units).
        seed: seed of the sampler (the model is not touched).
        n_steps: rollout length (default T).

    Returns:
        Rollout (S, n_steps, D / Z) and the sampled {"i", "j", "lam"} (S,) each.
    """
    import torch

    from vaedmp.models.base import Rollout

    if int(n) < 1:
        raise ConfigError("n", n, "a positive number of samples")
    if not (sigma >= 0 and math.isfinite(sigma)):
        raise ConfigError("sigma", sigma, "a finite, non-negative standard deviation")
    require_dynamics(model, "sample movements")
    gen = torch.Generator().manual_seed(int(seed))
    steps = demos.shape[1] if n_steps is None else int(n_steps)
    n_demos = demos.shape[0]
    i = torch.randint(n_demos, (int(n),), generator=gen)
    j = torch.randint(n_demos, (int(n),), generator=gen)
    lam = torch.rand(int(n), generator=gen, dtype=demos.dtype)
    s = latent_state(model, demos)
    with torch.no_grad():
        i_d, j_d, lam_d = i.to(demos.device), j.to(demos.device), lam.to(demos.device)
        w_s = (1 - lam_d)[:, None, None] * s.w[i_d] + lam_d[:, None, None] * s.w[j_d]  # (S, K, Z)
        g_s = (1 - lam_d)[:, None] * s.z_goal[i_d] + lam_d[:, None] * s.z_goal[j_d]  # (S, Z)
        noise = torch.randn(g_s.shape, generator=gen, dtype=g_s.dtype)
        g_s = g_s + sigma * noise.to(g_s.device)
        z = model.rollout_latent(s.z0[i_d], s.z_dot0[i_d], g_s, w_s, steps)  # (S, T, Z)
        return Rollout(x=model.decode(z), z=z), {"i": i, "j": j, "lam": lam}


def generate_samples(
    model: MovementModel, demos: Demonstrations, n: int, *, sigma: float = 0.1, seed: int = 0
) -> GeneratedMovement:
    """``n`` movements sampled around the demonstrations in latent space (:func:`sample_latent`).

    Args:
        model: a trained model with dynamics.
        demos: the data set sampled around.
        n: number of samples.
        sigma: standard deviation of the goal perturbation (latent units).
        seed: seed of the sampler.

    Returns:
        ``n`` trajectories of T steps in original units.
    """
    from vaedmp.models.base import model_input

    r, picks = sample_latent(
        model, model_input(model, demos.normalised()), n, sigma=sigma, seed=seed
    )
    return GeneratedMovement.from_rollout(
        demos,
        r,
        [
            f"sample[{s}]:{demos.labels[int(a)]}+{demos.labels[int(b)]}"
            for s, (a, b) in enumerate(zip(picks["i"], picks["j"]))
        ],
        {
            "kind": "sample",
            "sigma": sigma,
            "seed": seed,
            "lam": picks["lam"].tolist(),
            "demo": [int(i) for i in picks["i"]],
        },
    )
