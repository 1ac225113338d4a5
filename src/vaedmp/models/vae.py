"""The plain, frame-wise VAE (sec. II-B, eq. 7): the latent-space comparison of Fig. 6.

No time, no DMP: every frame is encoded and decoded on its own, with the encoder of eq. (12) and
the constant-variance decoder of eq. (16-17). Loss, annealed like eq. (21) (c scales the
likelihood and log p(z), not log q(z)); summed over dims, mean over batch and steps::

    loss = -c loglik + encoder_kl (E_q[log q(z)] - c E_q[log p(z)])

Shapes: B batch, L steps, D joints, Z latent.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from vaedmp.data.batch import Batch
from vaedmp.dmp.checks import check_int
from vaedmp.models.base import MovementModel
from vaedmp.models.components import (
    GaussianDecoder,
    GaussianEncoder,
    check_last_dim,
    expected_log_q,
    expected_log_std_normal,
    register_scalar,
)
from vaedmp.models.settings import GaussianSettings


@dataclass
class VAEConfig(GaussianSettings):
    """Plain VAE hyper-parameters: the sizes and :class:`~vaedmp.models.settings.GaussianSettings`.

    Attributes:
        n_dims: D (data-linked).
        n_steps: T (data-linked; kept for a uniform interface, the VAE does not use time).
        latent_dim: Z.
        hidden: hidden units of the encoder and decoder (d -> hidden -> d' -> hidden -> d).
    """

    n_dims: int
    n_steps: int
    latent_dim: int = 5
    hidden: int = 200

    def __post_init__(self) -> None:
        check_int("n_dims", self.n_dims, 1)
        check_int("n_steps", self.n_steps, 1)
        check_int("latent_dim", self.latent_dim, 1)
        check_int("hidden", self.hidden, 1)
        super().__post_init__()


class VAE(MovementModel):
    """Frame-wise VAE: no dynamics (it is no :class:`~vaedmp.models.base.DynamicsModel`)."""

    family = "vae"

    def __init__(self, config: VAEConfig):
        super().__init__()
        self.config = config
        c = config
        self.encoder = GaussianEncoder(
            c.n_dims, c.hidden, c.latent_dim, sigma_init=c.enc_sigma_init, sigma_floor=c.sigma_floor
        )
        self.decoder = GaussianDecoder(
            c.latent_dim,
            c.hidden,
            c.n_dims,
            sigma_init=c.dec_sigma_init,
            learn_sigma=c.learn_dec_sigma,
        )
        register_scalar(self, "encoder_kl", c.encoder_kl)

    @property
    def latent_dim(self) -> int:
        """Z, the config's ``latent_dim``."""
        return self.config.latent_dim

    def _check_frames(self, x: Tensor) -> None:
        check_last_dim(x, self.config.n_dims, "D joints")

    def encode(self, x: Tensor) -> Tensor:
        """(..., D) -> (..., Z) latent means."""
        self._check_frames(x)
        return self.encoder(x)[0]

    def decode(self, z: Tensor) -> Tensor:
        """(..., Z) -> (..., D) decoded means."""
        check_last_dim(z, self.config.latent_dim, "Z latent dims")
        return self.decoder(z)

    def draw_noise(self, batch: Batch) -> dict[str, Tensor]:
        """``"z"`` (B, L, Z): the standard-normal draws of the encoder samples."""
        x = batch.x
        shape = (*x.shape[:-1], self.config.latent_dim)
        return {"z": torch.randn(shape, dtype=x.dtype, device=x.device)}

    def loss(
        self, batch: Batch, c: float | Tensor = 1.0, noise: dict[str, Tensor] | None = None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Annealed negative ELBO (eq. 7) over every frame of the batch.

        ``noise``: the draws of :meth:`draw_noise` (default: drawn here).

        Returns:
            loss and detached terms: loglik_enc, log_q_z, log_p_z, kl_z, recon_mse.
        """
        x = batch.x  # (B, L, D)
        self._check_frames(x)
        noise = self.draw_noise(batch) if noise is None else noise
        mu, log_sigma = self.encoder(x)  # (B, L, Z)
        z = mu + torch.exp(log_sigma) * noise["z"]
        loglik = self.decoder.loglik(x, self.decoder(z)).mean()
        log_q_z = expected_log_q(log_sigma).sum(-1).mean()
        log_p_z = expected_log_std_normal(mu, log_sigma).sum(-1).mean()
        k = self.encoder_kl.to(log_q_z.dtype)  # a 0-dim buffer (register_scalar)
        loss = -c * loglik + k * (log_q_z - c * log_p_z)
        with torch.no_grad():
            terms = {
                "loglik_enc": loglik.detach(),
                "log_q_z": log_q_z.detach(),
                "log_p_z": log_p_z.detach(),
                "kl_z": (log_q_z - log_p_z).detach(),
                "recon_mse": ((self.decoder(mu) - x) ** 2).mean(),
            }
        return loss, terms

    def reconstruct(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, T, D) = decode(encode(x)), frame by frame."""
        return self.decode(self.encode(demos))
