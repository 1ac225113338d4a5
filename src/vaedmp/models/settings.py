"""The shared parts of the model configs: one dataclass per part, composed by inheritance.

Every family with dynamics shares :class:`DMPSettings` (the sizes and the DMP of ``dmp.core``);
the latent families add :class:`LatentDMPSettings`, the families with MLP_w (VAE-DMP and the
AE-DMP twin) :class:`MLPwSettings`; the Gaussian encoder and decoder of VAE-DMP and the plain
VAE have :class:`GaussianSettings`. The configs stay flat: a YAML ``model:`` section writes
``alpha``, ``n_basis``, ``h`` ... next to the family's own keys, and ``build_model(family,
**keys)`` passes them to the config class.

Validation has one style (:mod:`vaedmp.dmp.checks`) and one place for the DMP fields:
:meth:`DMPSettings.dmp_config` builds the :class:`~vaedmp.dmp.core.DMPConfig`, whose own checks
validate them; :meth:`DMPSettings.__post_init__` adds the sizes and the stability of eq. (8).
"""

from __future__ import annotations

from dataclasses import Field, dataclass, fields
from typing import Any, ClassVar, Literal, get_args

from vaedmp.dmp import core
from vaedmp.dmp.checks import (
    check_bool,
    check_choice,
    check_int,
    check_optional_positive,
    check_positive,
)
from vaedmp.errors import ConfigError

InitVelocity = Literal["two_states", "encoder"]

_DMP_FIELDS = frozenset(f.name for f in fields(core.DMPConfig))


def config_keys_of(config: Any) -> list[str]:
    """The keys of a config dataclass (or instance) in their one order: positional fields first.

    Within each group the order is that of the declarations; keyword-only parts such as
    :class:`GaussianSettings` come last.
    """
    ordered: list[Field] = sorted(fields(config), key=lambda f: f.kw_only)
    return [f.name for f in ordered]


@dataclass
class DMPSettings:
    """The fields of every model with a DMP: the data's sizes and the DMP of ``dmp.core``.

    Attributes:
        n_dims: D, the joints of the data (data-linked).
        n_steps: T, the demonstration length (data-linked); the DMP's step is
            dt = 1 / (n_steps - 1), a normalised duration of 1.
        n_basis: K basis functions (50 in the paper).
        alpha: damping constant relative to dt = 1 / (n_steps - 1). 25 is the usual choice of
            Ijspeert et al. (2013); with beta = alpha / 4 the system settles in about a third of
            the normalised duration, so the forcing term, not the attractor, shapes the
            movement, and alpha dt = 25 / 69 keeps the explicit step of eq. (8) stable at T = 70.
        beta: stiffness; None is critical damping beta = alpha / 4 (sec. III-A).
        basis: ``"time"`` (eq. 3) or ``"phase"`` (see :class:`vaedmp.dmp.core.DMPConfig`).
        goal_scaling: ``"none"``, ``"delta"`` (f (g - z0)) or ``"normalised"`` (sec. II-G).
        eta: the small constant of the ``"normalised"`` goal scaling.
    """

    #: the fewest demonstration steps the family accepts
    min_steps: ClassVar[int] = 2
    #: the shortest training subsequence (data.l_sub) the family trains on
    min_l_sub: ClassVar[int] = 1

    n_dims: int
    n_steps: int
    n_basis: int = 50
    alpha: float = 25.0
    beta: float | None = None
    basis: core.BasisKind = "time"
    goal_scaling: core.GoalScaling = "none"
    eta: float = 1e-3

    def __post_init__(self) -> None:
        check_int("n_dims", self.n_dims, 1)
        check_int("n_steps", self.n_steps, self.min_steps)
        cfg = self.dmp_config()  # validates the DMP fields
        radius = core.spectral_radius(cfg, self.dt)
        if not radius < 1.0:
            raise ConfigError(
                "n_steps",
                self.n_steps,
                f"enough steps for a stable DMP at alpha = {cfg.alpha}, tau = {cfg.tau} "
                f"(dt = 1/(n_steps - 1) gives spectral radius {radius:.3g} >= 1; use more "
                "steps or a smaller alpha)",
            )

    def dmp_config(self) -> core.DMPConfig:
        """The :class:`~vaedmp.dmp.core.DMPConfig` of the config's fields that it has."""
        return core.DMPConfig(**{k: v for k, v in vars(self).items() if k in _DMP_FIELDS})

    @property
    def dt(self) -> float:
        """The DMP's step, 1 / (n_steps - 1)."""
        return 1.0 / (self.n_steps - 1)


@dataclass
class LatentDMPSettings(DMPSettings):
    """:class:`DMPSettings` and the fields of every DMP in a latent space (VAE-DMP, AE-DMP).

    Attributes:
        latent_dim: d' = Z.
        hidden: units of the encoder's and decoder's (first) hidden layer.
        tau: the model's time constant of training and generation (1 reproduces the
            demonstration's duration); :meth:`DynamicsModel.rollout_latent` scales it.
        width: basis width as a multiple of the spacing of the centres.
        w_scale: the forcing weights are ``w_scale`` times the network's (or parameter's)
            output; None gives alpha beta, so that the output is in units of latent position
            (f = alpha beta Phi w' shifts the attractor by Phi w'), which keeps it O(1) while the
            forcing term needs accelerations of order alpha beta.
    """

    min_steps: ClassVar[int] = 3

    latent_dim: int = 5
    hidden: int = 200
    tau: float = 1.0
    width: float = 1.0
    w_scale: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("latent_dim", self.latent_dim, 1)
        check_int("hidden", self.hidden, 1)
        check_optional_positive("w_scale", self.w_scale)


@dataclass
class MLPwSettings(LatentDMPSettings):
    """:class:`LatentDMPSettings` and the fields of MLP_w (eq. 22) and the initial velocity.

    Attributes:
        h: output width of g1 in MLP_w (10 for the humanoid, 5 for the robot; eq. 22).
        init_velocity: ``"two_states"`` -- (z_2 - z_1) / dt from the first two encoded states, or
            ``"encoder"`` -- a network on x_{1:m} (sec. II-C4).
        init_frames: m for ``init_velocity="encoder"`` (2 <= m <= the subsequence length).
    """

    h: int = 10
    init_velocity: InitVelocity = "two_states"
    init_frames: int = 2

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("h", self.h, 1)
        check_choice("init_velocity", self.init_velocity, get_args(InitVelocity))
        check_int("init_frames", self.init_frames, 2)
        if self.init_frames > self.n_steps:
            raise ConfigError("init_frames", self.init_frames, f"at most n_steps = {self.n_steps}")


@dataclass(kw_only=True)
class GaussianSettings:
    """The fields of the Gaussian encoder and decoder (eq. 12, 16-17): VAE-DMP and the VAE.

    Keyword-only, so that a config class can add them to its own fields in any order.

    Attributes:
        encoder_kl: weight of the encoder's KL to N(0, I) (0 turns it off).
        learn_dec_sigma: learn the decoder's constant sigma (eq. 17) or keep ``dec_sigma_init``.
        dec_sigma_init: the decoder's initial (or fixed) sigma, in normalised data units.
        enc_sigma_init: the encoder's (and the noise network's) initial sigma.
        sigma_floor: the tiny floor added to the squared sigma outputs (eq. 12-13).
    """

    encoder_kl: float = 1.0
    learn_dec_sigma: bool = True
    dec_sigma_init: float = 0.1
    enc_sigma_init: float = 0.1
    sigma_floor: float = 1e-4

    def __post_init__(self) -> None:
        check_positive("encoder_kl", self.encoder_kl, allow_zero=True)
        check_bool("learn_dec_sigma", self.learn_dec_sigma)
        check_positive("dec_sigma_init", self.dec_sigma_init)
        check_positive("enc_sigma_init", self.enc_sigma_init)
        check_positive("sigma_floor", self.sigma_floor)
