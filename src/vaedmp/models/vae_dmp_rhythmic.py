"""Rhythmic VAE-DMP: VAE-DMP whose latent DMP is periodic (a phase oscillator and an anchor).

Everything of :mod:`vaedmp.models.vae_dmp` stays -- the encoder, the transition network g, the
decoder, the noise network and the loss of eq. (21) -- except the latent DMP's forcing term and
attractor (:mod:`vaedmp.dmp.rhythmic`):

* the basis is read at the phase phi_t = 2 pi t / (T - 1) of absolute step t instead of the
  canonical time: von Mises functions psi_i(phi) = exp(h (cos(phi - c_i) - 1)), normalised;
* the attractor is the latent anchor z_anchor = mean_t g(mu(x_t)) over the period (frames
  0 .. T-2; frame T-1 closes the cycle) instead of the encoded final frame;
* the forcing weights come from MLP_w (eq. 22) as in VAE-DMP: one movement per demonstration,
  so walking and jogging get their own weights without a class table, and an unseen cycle gets
  weights too;
* the forcing term is r Phi(phi) w with the amplitude factor r (1 in training) instead of goal
  scaling; the frequency factor is 1 / tau of the rollout contract. r scales the latent
  oscillation about the latent anchor exactly; in joint space the decoder shapes what it becomes.

The von Mises concentration (h of :mod:`vaedmp.dmp.rhythmic`) comes from the key ``width``; the
key ``h`` stays MLP_w's width of g1 (eq. 22).

The transition itself is eq. (8) unchanged, so training runs the same step loop
(:func:`vaedmp.dmp.core.transition_step`) and :meth:`VAEDMPRhythmic.rollout_rhythmic` generates
any number of periods (:func:`vaedmp.dmp.rhythmic.rollout_weights`, the same step).
A demonstration of T frames is one closed cycle (period P = T - 1 steps, dt = 1 / (T - 1)).

Shapes: B batch, L subsequence steps, T demonstration steps, D joints, Z latent, K basis.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from vaedmp.data.batch import Batch
from vaedmp.dmp import core
from vaedmp.dmp import rhythmic as R
from vaedmp.dmp.checks import check_int
from vaedmp.errors import ConfigError
from vaedmp.models.base import Rollout
from vaedmp.models.components import distinct_demos
from vaedmp.models.joint_dmp_rhythmic import rhythmic_rollout_latent
from vaedmp.models.vae_dmp import VAEDMP, VAEDMPConfig


@dataclass
class VAEDMPRhythmicConfig(VAEDMPConfig):
    """Rhythmic VAE-DMP: the keys of VAE-DMP, a periodic latent DMP (phase, anchor, amplitude).

    ``n_basis`` counts von Mises functions over the phase (at least 2) and ``width`` their width
    as a multiple of the spacing 2 pi / K; ``basis`` must stay ``"time"`` and ``goal_scaling``
    ``"none"`` (the phase basis and the amplitude factor replace them).
    """

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("n_basis", self.n_basis, 2)
        if self.goal_scaling != "none":
            raise ConfigError(
                "goal_scaling", self.goal_scaling, "'none' (a rhythmic DMP scales by amplitude)"
            )
        if self.basis != "time":
            raise ConfigError(
                "basis", self.basis, "'time' (the rhythmic basis is over the oscillator's phase)"
            )

    def rhythmic_config(self) -> R.RhythmicConfig:
        """The :class:`~vaedmp.dmp.rhythmic.RhythmicConfig` of the latent DMP's fields."""
        return R.RhythmicConfig(
            alpha=self.alpha, beta=self.beta, tau=self.tau, n_basis=self.n_basis, width=self.width
        )


class VAEDMPRhythmic(VAEDMP):
    """VAE-DMP with a rhythmic latent DMP; see the module docstring."""

    family = "vae_dmp_rhythmic"
    switchable = False

    def __init__(self, config: VAEDMPRhythmicConfig):
        if not isinstance(config, VAEDMPRhythmicConfig):
            raise ConfigError("config", type(config).__name__, "a VAEDMPRhythmicConfig")
        super().__init__(config)
        self.rhythm = config.rhythmic_config()

    def phi_table(self, device: torch.device | None = None) -> Tensor:
        """(T, K) von Mises activations at the phases 2 pi t / (T - 1), parameters' dtype."""
        dtype = next(self.parameters()).dtype
        device = torch.device(device) if device is not None else next(self.parameters()).device
        key = (dtype, device)
        if key not in self._phi_tables:
            n = self.config.n_steps
            phase = R.TWO_PI * torch.arange(n, dtype=torch.float64) / (n - 1)  # (T,)
            table = R.basis(phase, self.rhythm).to(device=device, dtype=dtype)
            self._phi_tables[key] = table
        return self._phi_tables[key]

    def anchors(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, Z) latent anchors: the mean encoding of frames 0 .. T-2."""
        self._check_demos(demos)
        return self.encode(demos[:, :-1]).mean(dim=1)

    def batch_forcing(self, batch: Batch) -> tuple[Tensor, Tensor]:
        """The anchor (B, Z) and forcing term Phi(phi_t) w (B, L-1, Z) of a batch's subsequences."""
        if batch.table is not None:
            anchor = self.anchors(batch.table)[batch.demo_index]
        else:
            demos, inverse = distinct_demos(batch)
            anchor = self.anchors(demos)
            anchor = anchor if inverse is None else anchor[inverse]
        phi = self.phi_table(batch.t.device)[batch.t[:, :-1]]  # (B, L-1, K)
        return anchor, core.forcing(phi, self.batch_weights(batch))

    def demo_dynamics(self, demos: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(N, T, D) -> z0, z_dot0, z_anchor (N, Z) each and w (N, K, Z)."""
        self._check_demos(demos)
        z0, z_dot0 = self.initial_state(demos)
        return z0, z_dot0, self.anchors(demos), self.forcing_weights(demos)

    def rollout_latent(
        self, z0, z_dot0, z_goal, w, n_steps, *, tau=1.0, z_goal_fit=None, z0_fit=None
    ):
        """The rollout contract with ``z_goal`` the latent anchor (N, Z); see the base class."""
        return rhythmic_rollout_latent(self, z0, z_dot0, z_goal, w, n_steps, tau)

    def rollout_rhythmic(
        self,
        demos: Tensor,
        n_steps: int,
        *,
        frequency: float | Tensor = 1.0,
        amplitude: float | Tensor = 1.0,
    ) -> Rollout:
        """(N, T, D) -> Rollout of ``n_steps`` steps with frequency and amplitude factors.

        Starts at the encoded first frame with the two-state velocity, both modulated like
        :func:`vaedmp.dmp.rhythmic.rollout` (z0 = anchor + r (z_1 - anchor), velocity times r
        and the frequency factor); eps = 0.
        """
        z0, z_dot0, anchor, w = self.demo_dynamics(demos)
        z = R.rollout_weights(
            w, anchor, z0, z_dot0, self.rhythm, n_steps, self.config.n_steps - 1, self.dt,
            frequency=frequency, amplitude=amplitude,
        )  # fmt: skip
        return Rollout(x=self.decode(z), z=z)
