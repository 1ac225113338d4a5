"""AE-DMP twin: an ablation -- VAE-DMP without its noise, NOT the paper's ref. [5].

The same MLP_w (eq. 22), the same latent DMP and the same l_sub subsequence training as VAE-DMP,
with every stochastic part removed: no encoder noise, no KL terms, no inferred transition noise,
no transition network. It isolates what the variational parts of VAE-DMP add. The paper's own
baseline "AE-DMP single" (ref. [5], Chen et al. 2015: a denoising deep autoencoder with the DMP
forcing weights as network parameters) is :mod:`vaedmp.models.ae_dmp`.

The encoder is z = MLP(x) (d -> hidden -> d'), the decoder
x = MLP(z) (d' -> hidden -> d). The latent DMP has no state-dependent control, so its path over a
subsequence is the closed-form rollout of ``dmp.core`` from the encoded first state.

Loss on B subsequences (B, L, D), squared errors summed over D, mean over batch and steps::

    loss = frame_weight * SE(decode(encode(x_t)), x_t) + dmp_weight * SE(decode(z_dmp_t), x_t)

The annealing weight ``c`` of eq. (21) has no role here (there is no noise term) and is ignored.

Shapes: B batch, L subsequence steps, T demonstration steps, D joints, Z latent, K basis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from torch import Tensor

from vaedmp.data.batch import Batch
from vaedmp.dmp import core
from vaedmp.dmp.checks import check_positive
from vaedmp.models.components import MLP, LatentDMPModel
from vaedmp.models.settings import MLPwSettings


@dataclass
class AEDMPTwinConfig(MLPwSettings):
    """AE-DMP twin hyper-parameters: the latent DMP and MLP_w of ``MLPwSettings``, and the weights.

    Attributes:
        frame_weight: weight of the frame path (encode, decode every frame).
        dmp_weight: weight of the DMP path (closed-form latent rollout, decoded).
    """

    #: the DMP path's initial velocity is (z_2 - z_1) / dt of every training subsequence (no
    #: one-frame path, unlike VAE-DMP's eq. 14)
    min_l_sub: ClassVar[int] = 2

    frame_weight: float = 1.0
    dmp_weight: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive("frame_weight", self.frame_weight, allow_zero=True)
        check_positive("dmp_weight", self.dmp_weight, allow_zero=True)


class AEDMPTwin(LatentDMPModel):
    """Deterministic autoencoder with VAE-DMP's MLP_w and latent DMP (an ablation, not ref. [5])."""

    family = "ae_dmp_twin"

    def __init__(self, config: AEDMPTwinConfig):
        super().__init__()
        self.config = config
        self.encoder = MLP(config.n_dims, [config.hidden], config.latent_dim)
        self.decoder = MLP(config.latent_dim, [config.hidden], config.n_dims)
        self._build_mlp_w(config)

    def loss(
        self, batch: Batch, c: float | Tensor = 1.0, noise: dict[str, Tensor] | None = None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Frame path + DMP path squared errors; ``c`` and ``noise`` are ignored (no noise).

        Returns:
            loss (scalar) and detached terms: se_frame, se_dmp (summed over D), recon_mse
            (DMP path, per element), recon_mse_enc (frame path, per element).
        """
        x = batch.x  # (B, L, D)
        self._check_subsequence(x)
        z = self.encode(x)  # (B, L, Z)
        x_frame = self.decode(z)  # (B, L, D)
        z_goal, f = self.batch_forcing(batch)  # (B, Z), (B, L-1, Z)
        z_dmp = core.rollout_positions(self.dmp, self.dt, z[:, 0], self._velocity(x, z), z_goal, f)
        x_dmp = self.decode(z_dmp)  # (B, L, D)
        se_frame = ((x_frame - x) ** 2).sum(-1).mean()
        se_dmp = ((x_dmp[:, 1:] - x[:, 1:]) ** 2).sum(-1).mean()
        loss = self.config.frame_weight * se_frame + self.config.dmp_weight * se_dmp
        terms = {
            "se_frame": se_frame.detach(),
            "se_dmp": se_dmp.detach(),
            "recon_mse": ((x_dmp[:, 1:] - x[:, 1:]) ** 2).mean().detach(),
            "recon_mse_enc": ((x_frame - x) ** 2).mean().detach(),
        }
        return loss, terms

    def reconstruct(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, T, D): ``generate(demos).x``.

        Without noise the training path over whole demonstrations is the closed-form latent DMP
        rollout.
        """
        return self.generate(demos).x
