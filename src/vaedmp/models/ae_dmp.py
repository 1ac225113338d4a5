"""AE-DMP, the paper's ref. [5]: a DMP in the feature layer of a deep denoising autoencoder.

Chen, Bayer, Urban, van der Smagt, Humanoids 2015 -- the "AE-DMP single" of Fig. 4.

What [5] fixes, as the VAE-DMP paper reports it: a deep *denoising* autoencoder finds a feature
(latent) space; the DMP lives in the feature layer and the whole is trained as one network, by
back-propagation through the DMP; for several movements a sparsity penalty on the feature-layer
neurons separates them; in Fig. 4 one autoencoder is trained per movement type (5-D features).
There is no encoder noise, no KL term, no inferred transition noise and no MLP_w: the DMP's
forcing weights of the one movement are parameters of the network.

Network (ReLU hidden layers, identity feature and output layers)::

    encoder  x (D) -> hidden -> hidden2 -> z (Z)      decoder  z (Z) -> hidden2 -> hidden -> x (D)

Loss on a batch (B subsequences x (B, L, D) cut from U distinct demonstrations (U, T, D)),
squared errors summed over D and averaged over the rest::

    loss = frame_weight * SE(decode(encode(corrupt(x_t))), x_t)           (denoising frame path)
         + dmp_weight   * SE(decode(z_dmp_t), x_t), t = 2..T, per demo     (DMP path, whole movement)
         + sparsity     * mean |encode(corrupt(x_t))|                       (feature-layer L1)

with z_dmp the zero-noise closed-form rollout (``dmp.core.rollout``) from z_1 = encode(x_1),
z_dot_1 = (encode(x_2) - encode(x_1)) / dt and goal encode(x_T), forcing f = Phi (w_scale w).
The annealing weight ``c`` of eq. (21) has no role here (no noise term) and is ignored.

For the deterministic ablation with VAE-DMP's MLP_w and l_sub training see
:mod:`vaedmp.models.ae_dmp_twin`.

Shapes: B batch, L subsequence steps, U distinct demonstrations, T demonstration steps, D joints,
Z latent (feature) dims, K basis functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor, nn

from vaedmp.data.batch import Batch
from vaedmp.dmp.checks import check_int, check_positive
from vaedmp.errors import ConfigError, DataError
from vaedmp.models.base import Rollout
from vaedmp.models.components import MLP, LatentDMPModel, distinct_demos, register_scalar
from vaedmp.models.settings import LatentDMPSettings


@dataclass
class AEDMPConfig(LatentDMPSettings):
    """AE-DMP [5] hyper-parameters (no MLP_w, so no ``h``; no velocity network).

    The fields of :class:`~vaedmp.models.settings.LatentDMPSettings` (``latent_dim`` is the
    width of the feature layer that holds the DMP, 5 in Fig. 4; ``hidden`` the units of the
    encoder's first hidden layer, the decoder's last; ``w_scale`` scales the parameter ``w``),
    and:

    Attributes:
        hidden2: units of the second hidden layer of the encoder (the first of the decoder).
        corruption: std of the additive Gaussian corruption of the encoder input in training
            (normalised data units); 0 turns it off.
        mask_fraction: share of input values set to 0 (the joint mean) in training (masking
            noise, applied before the Gaussian noise); 0 turns it off.
        sparsity: weight of the L1 penalty mean |z| on the feature-layer activations.
        frame_weight: weight of the (denoising) frame path.
        dmp_weight: weight of the DMP path.
    """

    #: the initial velocity is always the two-state estimate (read by LatentDMPModel)
    init_velocity: ClassVar[str] = "two_states"
    init_frames: ClassVar[int] = 2
    #: the DMP path's initial velocity is (z_2 - z_1) / dt of every training subsequence
    min_l_sub: ClassVar[int] = 2

    hidden2: int = 100
    corruption: float = 0.1
    mask_fraction: float = 0.0
    sparsity: float = 0.0
    frame_weight: float = 1.0
    dmp_weight: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("hidden2", self.hidden2, 1)
        check_positive("corruption", self.corruption, allow_zero=True)
        check_positive("mask_fraction", self.mask_fraction, allow_zero=True)
        if not self.mask_fraction < 1.0:
            raise ConfigError("mask_fraction", self.mask_fraction, "a share in [0, 1)")
        check_positive("sparsity", self.sparsity, allow_zero=True)
        check_positive("frame_weight", self.frame_weight, allow_zero=True)
        check_positive("dmp_weight", self.dmp_weight, allow_zero=True)


class AEDMP(LatentDMPModel):
    """AE-DMP [5]: a deep denoising autoencoder with one movement's DMP in its feature layer.

    Choices where [5] (as the VAE-DMP paper reports it) leaves things open, with the reasons:

    * Layer sizes D -> 200 -> 100 -> Z (mirrored decoder), ReLU, identity feature layer: [5] is
      a *deep* autoencoder; 200 is VAE-DMP's width (sec. III-A) and a narrower second layer
      tapers towards the 5-D features; the identity feature layer lets the DMP move freely.
    * Corruption: additive Gaussian noise of std ``corruption`` = 0.1 (normalised units) on the
      encoder input, masking (``mask_fraction``) available but off by default; joint angles are
      real-valued, for which Gaussian corruption is the usual denoising choice, and 0.1 is small
      against the joints' ranges. Only in training mode (``self.training``): ``encode``,
      ``generate``, ``reconstruct`` and the eval-mode loss are deterministic.
    * The corruption acts on the frame path only; the DMP path encodes the clean x_1, x_2, x_T:
      the two-state initial velocity (z_2 - z_1) / dt would amplify input noise by 1 / dt =
      T - 1, and a movement is generated from clean frames. The frame path trains the shared
      encoder as a denoiser.
    * Sparsity: an L1 penalty ``sparsity * mean |z|`` on the frame path's feature-layer
      activations, default 0: [5] adds a sparsity penalty only to separate several movements,
      and Fig. 4's "AE-DMP single" holds one; L1 because the feature layer is linear (a KL to a
      target firing rate needs sigmoid units). With an identity feature layer the decoder can
      undo a smaller feature scale, so keep the weight small if you use it.
    * Initial velocity: the two-state estimate from the first two encoded frames (sec. II-C4);
      [5] has no velocity network.
    * Whole-movement training: the DMP path rolls out every distinct demonstration of the batch
      (``batch.demo`` deduplicated by ``demo_index``) over all T steps, as [5] predates
      l_sub-subsequence training; the frame path uses the batch's frames (``configs/ae_dmp.yaml``
      sets l_sub = n_steps, so these are the whole movements too). Step 1 of the DMP path is
      decode(encode(x_1)), the frame path's job, and is left out of its error.
    * One w per model: ``w`` (K, Z) is an ``nn.Parameter``, the same for every demonstration (one
      movement per autoencoder, Fig. 4), started at 0 (no forcing: the attractor's path from
      start to goal) and scaled by ``w_scale`` = alpha beta so that it is O(1).
    * Start z_1 = encode(x_1) and goal encode(x_T) of each demonstration, as in VAE-DMP.
    """

    family = "ae_dmp"

    def __init__(self, config: AEDMPConfig):
        super().__init__()
        self.config = config  # type: ignore[assignment]
        c = config
        self.encoder = MLP(c.n_dims, [c.hidden, c.hidden2], c.latent_dim)
        self.decoder = MLP(c.latent_dim, [c.hidden2, c.hidden], c.n_dims)
        register_scalar(self, "w_scale", self._build_dynamics(c))
        self.w = nn.Parameter(torch.zeros(c.n_basis, c.latent_dim))  # (K, Z), one movement
        self.velocity_encoder = None  # LatentDMPModel._velocity: the two-state estimate

    # -- autoencoder (encode is deterministic: the corruption is applied in loss only) ---------
    def draw_noise(self, batch: Batch) -> dict[str, Tensor]:
        """The corruption's draws for ``batch.x`` (see :meth:`corruption_draws`)."""
        return self.corruption_draws(batch.x)

    def corruption_draws(self, x: Tensor) -> dict[str, Tensor]:
        """The draws of corrupting ``x`` (training mode only; none in eval mode).

        ``"mask"`` uniform and ``"corruption"`` standard normal, each of x's shape, where
        ``mask_fraction`` / ``corruption`` are > 0.
        """
        c = self.config
        noise: dict[str, Tensor] = {}
        if self.training and c.mask_fraction > 0:
            noise["mask"] = torch.rand(x.shape, dtype=x.dtype, device=x.device)
        if self.training and c.corruption > 0:
            noise["corruption"] = torch.randn(x.shape, dtype=x.dtype, device=x.device)
        return noise

    def corrupt(self, x: Tensor, noise: dict[str, Tensor] | None = None) -> Tensor:
        """The denoising corruption of an encoder input (training mode only; else x itself).

        ``noise``: the draws of :meth:`draw_noise` for a batch whose ``x`` is ``x`` (default:
        drawn here).
        """
        c = self.config
        if not self.training:
            return x
        if noise is None:
            noise = self.corruption_draws(x)
        if "mask" in noise:
            x = x * (noise["mask"] >= c.mask_fraction).to(x.dtype)
        if "corruption" in noise:
            x = x + c.corruption * noise["corruption"]
        return x

    # -- the DMP in the feature layer --------------------------------------------------------
    def forcing_weights(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, K, Z): ``w_scale * w``, the same for every demonstration."""
        self._check_demos(demos)
        return (self.w_scale * self.w).expand(demos.shape[0], -1, -1)

    # -- training ----------------------------------------------------------------------------
    def loss(
        self, batch: Batch, c: float | Tensor = 1.0, noise: dict[str, Tensor] | None = None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Denoising frame path + whole-movement DMP path + feature-layer L1; ``c`` is ignored.

        ``noise``: the corruption's draws (:meth:`draw_noise`; default drawn here). Where the
        batch carries the data set's ``table``, the DMP path rolls out every table row and
        averages over the rows the batch uses: the same value as the distinct demonstrations.

        Returns:
            loss (scalar) and detached terms: se_frame, se_dmp (summed over D), sparsity_penalty
            (mean |z| of the frame path), recon_mse (DMP path, per element), recon_mse_enc
            (frame path, per element).
        """
        cfg = self.config
        x = batch.x  # (B, L, D)
        self._check_subsequence(x)
        noise = self.draw_noise(batch) if noise is None else noise
        z = self.encode(self.corrupt(x, noise))  # (B, L, Z)
        x_frame = self.decode(z)  # (B, L, D)
        demos, used = self._dmp_demos(batch)  # (U, T, D), (U,) weight of each row
        x_dmp = self.generate(demos).x  # (U, T, D), clean encodings, with gradients
        err_frame = (x_frame - x) ** 2
        err_dmp = ((x_dmp[:, 1:] - demos[:, 1:]) ** 2) * used[:, None, None]  # (U, T-1, D)
        rows = used.sum() * (demos.shape[1] - 1)  # the steps of the demonstrations used
        se_frame = err_frame.sum(-1).mean()
        se_dmp = err_dmp.sum() / rows
        penalty = z.abs().mean()
        loss = cfg.frame_weight * se_frame + cfg.dmp_weight * se_dmp + cfg.sparsity * penalty
        terms = {
            "se_frame": se_frame.detach(),
            "se_dmp": se_dmp.detach(),
            "sparsity_penalty": penalty.detach(),
            "recon_mse": (err_dmp.sum() / (rows * demos.shape[2])).detach(),
            "recon_mse_enc": err_frame.mean().detach(),
        }
        return loss, terms

    def _dmp_demos(self, batch: Batch) -> tuple[Tensor, Tensor]:
        """The whole demonstrations the DMP path rolls out and the weight (0 or 1) of each.

        The distinct demonstrations of the batch (weights 1), or, where the batch carries the
        data set's ``table``, every table row weighted by whether the batch uses it.
        """
        if batch.table is not None:
            demos = batch.table
            used = torch.zeros(demos.shape[0], dtype=demos.dtype, device=demos.device)
            used = used.index_fill(0, batch.demo_index, 1.0)  # (N,)
        else:
            demos, _ = distinct_demos(batch)  # (U, T, D)
            used = torch.ones(demos.shape[0], dtype=demos.dtype, device=demos.device)
        if demos.shape[1] != self.config.n_steps:
            raise DataError(
                f"AE-DMP rolls out whole demonstrations of n_steps = {self.config.n_steps} "
                f"steps, got batch.demo of shape {tuple(batch.demo.shape)}"
            )
        return demos, used

    def generate(self, demos: Tensor) -> Rollout:
        """(N, T, D) -> Rollout: the zero-noise closed-form rollout of each demonstration.

        It starts at encode(x_1) with the two-state initial velocity and runs to the goal
        encode(x_T), with the model's one set of forcing weights ``w_scale * w``.
        """
        return super().generate(demos)

    def reconstruct(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, T, D): ``generate(demos).x``.

        Without a noise path the training path over whole demonstrations is the closed-form
        DMP rollout.
        """
        return self.generate(demos).x
