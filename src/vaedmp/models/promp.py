"""The ProMP baseline (Paraschos et al. 2013) as a :class:`DynamicsModel`: one ProMP per type.

The paper's related work and its named competitor (DR-ProMP) represent a movement type as a
Gaussian over basis weights. This family fits, in closed form and in the normalised joint space,
one ``movement_primitives.promp.ProMP`` per movement type of the training demonstrations; the
batched math is :mod:`vaedmp.dmp.promp` (the library's basis, weight layout and conditioning,
written in torch so that every row and every movement type is handled at once), and
:meth:`ProMP.library_promp` hands any type to the library itself (sampling, variances,
velocities). No networks, no gradient steps: ``trainable = False``, trained by ``train()`` with
one epoch, like the joint-space DMP; the latent space is the joint space (Z = D).

What the evaluation paths and the generalisation mean for a ProMP (the decisions of this model):

* movement type of a demonstration: its label where it is a training demonstration (the fit
  stores them), else the type under whose weight distribution its ridge weights are most likely
  (ProMP recognition; the model is given tensors, not labels);
* ``reconstruct``: the demonstration's own ridge weights through the basis, Psi w_i -- what the
  ProMP's basis represents of that demonstration (the analogue of the joint DMP's fit);
* ``generate``: the ProMP of the demonstration's type conditioned on two via-points, its start
  (step 0) and its goal (step T - 1): the type's mean shape through the given end points. Nothing
  else of the demonstration is used, so on held-out demonstrations this is generalisation;
* a new goal (``generalize.change_goal``, ``vaedmp generate --goal``): the type's ProMP
  conditioned on the start and the new goal (via-point at the last step);
* switching (``generalize.switch_movement``, eq. 23's activations eta): at every step the two
  types' conditioned marginals are mixed with the activations -- the product of the tempered
  Gaussians (``blend="product"``, the ProMP blending) or their weighted mean (``"mean"``).

The generalisation layer talks to every family through ``initial_state``, ``forcing_weights``
and ``rollout_latent``. Here ``forcing_weights`` gives the mean weights of each demonstration's
type, (N, K, D), and ``rollout_latent`` reads the types' activations back from the weights it
gets: the coefficients of the types' mean weights (least squares; exact for any convex
combination, such as eq. 23's per-step blend). A type's goal is the goal of the last step at
which its activation peaks; it is conditioned on the start where it is active at step 0.
``z_dot0`` and the goal-scaling arguments are not used (the via-points replace them).

Shapes: N demonstrations, T steps, D joints (= Z), K basis functions, L movement types.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from vaedmp.data.batch import Batch
from vaedmp.dmp import promp as P
from vaedmp.dmp.checks import check_choice, check_int, check_positive
from vaedmp.errors import ConfigError, DataError, VaedmpError
from vaedmp.models.base import DynamicsModel, JointSpaceLatent, Rollout

_BUFFERS = ("mean", "cov", "demos", "demo_types", "type_names")
#: the movement type of every demonstration when ``fit_closed_form`` gets no labels
ONE_TYPE = "movement"
#: relative residual above which weights are no combination of the types' mean weights
_COMBINATION_TOL = 1e-4


@dataclass
class ProMPConfig:
    """ProMP baseline (Paraschos et al. 2013): one ProMP per movement type, in closed form.

    Attributes:
        n_dims: D, the joints of the data (data-linked).
        n_steps: T, the demonstration length (data-linked); the phase is s = t / (T - 1).
        n_basis: K normalised Gaussian basis functions per joint (at least 2).
        reg: ridge coefficient of each demonstration's weight fit, > 0.
        cov_reg: added to the diagonal of every weight covariance (normalised units squared),
            so that a type with few demonstrations still has a proper Gaussian; > 0.
        via_sigma: standard deviation of the via-points (start and goal), normalised units, > 0.
        blend: how switching mixes two types: ``"product"`` (of the Gaussians) or ``"mean"``.
    """

    n_dims: int
    n_steps: int
    n_basis: int = 20
    reg: float = 1e-6
    cov_reg: float = 1e-4
    via_sigma: float = 1e-4
    blend: P.BlendKind = "product"

    def __post_init__(self) -> None:
        check_int("n_dims", self.n_dims, 1)
        check_int("n_steps", self.n_steps, 2)
        check_int("n_basis", self.n_basis, 2)
        check_positive("reg", self.reg)
        check_positive("cov_reg", self.cov_reg)
        check_positive("via_sigma", self.via_sigma)
        check_choice("blend", self.blend, P.BLENDS)


class ProMP(JointSpaceLatent, DynamicsModel):
    """One ProMP per movement type, fitted in closed form; see the module docstring."""

    family = "promp"
    trainable = False
    fit_per_type = True

    def __init__(self, config: ProMPConfig) -> None:
        super().__init__()
        if not isinstance(config, ProMPConfig):
            raise ConfigError("config", type(config).__name__, "a ProMPConfig")
        self.config = config
        dk = config.n_dims * config.n_basis
        self.register_buffer("mean", torch.zeros(0, dk))  # (L, D K) joint-major
        self.register_buffer("cov", torch.zeros(0, dk, dk))  # (L, D K, D K)
        self.register_buffer("demos", torch.zeros(0, config.n_steps, config.n_dims))  # (N, T, D)
        self.register_buffer("demo_types", torch.zeros(0, dtype=torch.long))  # (N,)
        self.register_buffer("type_names", torch.zeros(0, dtype=torch.uint8))  # JSON, UTF-8

    # -- helpers -------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """The step of the normalised duration, 1 / (n_steps - 1)."""
        return 1.0 / (self.config.n_steps - 1)

    @property
    def fitted(self) -> bool:
        """True once :meth:`fit_closed_form` has stored the types' distributions."""
        return self.mean.shape[0] > 0

    @property
    def movement_types(self) -> list[str]:
        """The L movement types, in the order of the stored distributions."""
        if not self.type_names.numel():
            return []
        return list(json.loads(bytes(self.type_names.tolist()).decode()))

    def _require_fitted(self) -> None:
        if not self.fitted:
            raise VaedmpError("the ProMP is not fitted: train it (or call fit_closed_form) first")

    def _basis(self, n_steps: int, tau: float = 1.0) -> Tensor:
        s = P.phases(n_steps, self.config.n_steps, tau, device=self.mean.device)
        return P.basis(s, self.config.n_basis)  # (S, K) float64

    def _type_index(self, movement: str) -> int:
        names = self.movement_types
        if movement not in names:
            raise ConfigError("movement", movement, f"one of the ProMP's movement types {names}")
        return names.index(movement)

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args, **kwargs):
        # the number of types and demonstrations is not known before loading: adopt the shapes
        for name in _BUFFERS:
            key = prefix + name
            if key in state_dict:
                self._buffers[name] = torch.empty_like(state_dict[key], device=self.mean.device)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # -- training ------------------------------------------------------------------------
    def fit_closed_form(self, demos: Tensor, labels: Sequence[str] | None = None) -> None:
        """Fit one ProMP per movement type to (N, T, D) demonstrations with (N,) labels.

        ``labels`` None makes every demonstration one type (:data:`ONE_TYPE`).
        """
        self._check(demos)
        n = demos.shape[0]
        labels = [ONE_TYPE] * n if labels is None else [str(x) for x in labels]
        if len(labels) != n:
            raise DataError(
                f"labels must name the movement type of all {n} demonstrations, got {len(labels)}"
            )
        names = sorted(set(labels))
        types = torch.tensor([names.index(x) for x in labels], device=demos.device)
        phi = self._basis(self.config.n_steps).to(demos.device)
        w = P.fit_weights(demos, phi, self.config.reg)  # (N, D K)
        dists = [
            P.weight_distribution(w[types == i], self.config.cov_reg) for i in range(len(names))
        ]
        dtype = self.mean.dtype
        self._buffers["mean"] = torch.stack([m for m, _ in dists]).to(dtype)
        self._buffers["cov"] = torch.stack([c for _, c in dists]).to(dtype)
        self._buffers["demos"] = demos.detach().clone()
        self._buffers["demo_types"] = types
        blob = list(json.dumps(names).encode())
        self._buffers["type_names"] = torch.tensor(blob, dtype=torch.uint8, device=demos.device)

    def loss(
        self, batch: Batch, c: float | Tensor = 1.0, noise: dict[str, Tensor] | None = None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """A zero loss without gradient (closed form) and the batch's reconstruction MSE."""
        with torch.no_grad():
            mse = ((self.reconstruct(batch.demo) - batch.demo) ** 2).mean()
        return torch.zeros((), dtype=batch.demo.dtype, device=batch.demo.device), {"recon_mse": mse}

    # -- types and the two evaluation paths ----------------------------------------------
    def types_of(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N,) type indices: the stored label, else the most likely type."""
        self._require_fitted()
        self._check(demos)
        out = torch.full((demos.shape[0],), -1, dtype=torch.long, device=demos.device)
        stored = self.demos
        if stored.dtype == demos.dtype and stored.device == demos.device:
            for i in range(demos.shape[0]):
                same = (stored == demos[i]).flatten(1).all(1).nonzero()
                if same.numel():
                    out[i] = self.demo_types[same[0, 0]]
        unknown = out < 0
        if unknown.any():
            phi = self._basis(self.config.n_steps)
            w = P.fit_weights(demos[unknown], phi, self.config.reg)
            ll = P.log_likelihood(w, self.mean.double(), self.cov.double())  # (M, L)
            out[unknown] = ll.argmax(1)
        return out

    def reconstruct(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, T, D): each demonstration's own ridge weights through the basis."""
        self._check(demos)
        phi = self._basis(self.config.n_steps).to(demos.device)
        w = P.fit_weights(demos, phi, self.config.reg)
        return P.trajectory(w, phi).to(demos.dtype)

    def generate(self, demos: Tensor) -> Rollout:
        """(N, T, D) -> Rollout (x = z): the type's ProMP through the start and the goal."""
        z0, z_dot0 = self.initial_state(demos)
        w = self.forcing_weights(demos)
        z = self.rollout_latent(z0, z_dot0, demos[:, -1], w, self.config.n_steps)
        return Rollout(x=z, z=z)

    # -- the generalisation interface ----------------------------------------------------
    def forcing_weights(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, K, D): the mean weights of each demonstration's movement type."""
        k, d = self.config.n_basis, self.config.n_dims
        mean = self.mean[self.types_of(demos)]  # (N, D K)
        return mean.reshape(-1, d, k).transpose(1, 2).to(demos.dtype).clone()

    def initial_state(self, demos: Tensor) -> tuple[Tensor, Tensor]:
        """(N, T, D) -> y0, (y_1 - y_0) / dt, each (N, D) (the velocity is not used)."""
        self._check(demos)
        return demos[:, 0].clone(), (demos[:, 1] - demos[:, 0]) / self.dt

    def rollout_latent(
        self,
        z0: Tensor,
        z_dot0: Tensor,
        z_goal: Tensor,
        w: Tensor,
        n_steps: int,
        *,
        tau: float = 1.0,
        z_goal_fit: Tensor | None = None,
        z0_fit: Tensor | None = None,
    ) -> Tensor:
        """The conditioned (and blended) ProMP mean, (N, n_steps, D); see the module docstring.

        Args:
            z0: (N, D) start, the via-point at step 0 of the types active there.
            z_dot0: (N, D) not used.
            z_goal: (N, D) goal, or (N, n_steps - 1, D) one per transition (switching).
            w: (N, K, D) or (N, n_steps - 1, K, D): combinations of the types' mean weights
                (:meth:`forcing_weights`); their coefficients are the types' activations.
            n_steps: steps of the result (>= 2); phase s_t = min(t / ((T - 1) tau), 1).
            tau: time scaling (> 0): tau > 1 traces the same path tau times slower.
            z_goal_fit: not used (the via-points replace the DMP's goal scaling).
            z0_fit: not used.
        """
        check_positive("tau", tau)
        check_int("n_steps", n_steps, 2)
        self._require_fitted()
        n = n_steps - 1
        if not (w.dim() == 3 or (w.dim() == 4 and w.shape[1] == n)):
            raise DataError(f"w must be (N, K, D) or (N, {n}, K, D), got {tuple(w.shape)}")
        if not (z_goal.dim() == 2 or (z_goal.dim() == 3 and z_goal.shape[1] == n)):
            raise DataError(f"z_goal must be (N, D) or (N, {n}, D), got {tuple(z_goal.shape)}")
        act = self._activations(w if w.dim() == 4 else w[:, None])  # (N, 1 | n, L)
        goals = (z_goal if z_goal.dim() == 3 else z_goal[:, None]).double()  # (N, 1 | n, D)
        length = max(act.shape[1], goals.shape[1])
        act = act.expand(-1, length, -1)
        goals = goals.expand(-1, length, -1)
        g = _type_goals(act, goals)  # (N, L, D)
        per_step = torch.cat([act[:, :1], act], 1) if length == n else act
        per_step = per_step.expand(-1, n_steps, -1)  # (N, S, L)
        # the types active at step 0 take the start (and, as it changes nothing, the inactive)
        start_on = (per_step[:, 0] > 0) | (per_step.amax(1) == 0)  # (N, L)
        out = self._rollout(z0.double(), start_on, g, per_step, n_steps, tau)
        return out.to(z0.dtype)

    def _activations(self, w: Tensor) -> Tensor:
        """(N, S', K, D) weights -> (N, S', L) coefficients of the types' mean weights.

        Each row's coefficients are solved over the types whose mean some step of the row
        equals (a generation is one type's mean, a switch from A to B starts at A's and ends at
        B's), or over every type where no step equals one. Least squares over every type is
        ambiguous when the types' mean weights are linearly dependent (more types than the D K
        weights: one joint and a label per demonstration), and is not the one-hot of the type
        that gave the weights.
        """
        wf = w.double().transpose(-1, -2).reshape(*w.shape[:2], -1)  # (N, S', D K) joint-major
        means = self.mean.double()  # (L, D K)
        c = torch.stack([_coefficients(row, means) for row in wf])  # (N, S', L)
        resid = (c @ means - wf).norm(dim=-1)
        scale = wf.norm(dim=-1) + means.norm(dim=-1).max()
        if (resid > _COMBINATION_TOL * scale).any():
            raise DataError(
                "w must combine the ProMP's movement-type mean weights (as forcing_weights "
                f"gives them); the largest residual is {float((resid / scale).max()):.3g}"
            )
        snapped = torch.where((c - c.round()).abs() < 1e-6, c.round(), c)
        if (snapped < 0).any() or ((snapped.sum(-1) - 1).abs() > 1e-6).any():
            raise DataError(
                "w must be a convex combination of the ProMP's movement-type mean weights "
                "(activations >= 0 that sum to 1)"
            )
        return snapped / snapped.sum(-1, keepdim=True)

    def _rollout(
        self,
        z0: Tensor | None,
        start_on: Tensor,
        goals: Tensor,
        act: Tensor,
        n_steps: int,
        tau: float,
    ) -> Tensor:
        """Condition every (row, type) on its via-points and blend: (N, S, D) float64.

        ``z0`` (N, D) (None: no start via-point), ``start_on`` (N, L) which types take it,
        ``goals`` (N, L, D) each type's goal, ``act`` (N, S, L) per-step activations.
        """
        c = self.config
        n_rows, n_types = goals.shape[:2]
        via = P.basis(torch.tensor([0.0, 1.0], dtype=torch.float64, device=goals.device), c.n_basis)
        mean = self.mean.double()[None].expand(n_rows, -1, -1)  # (N, L, D K)
        cov = self.cov.double()
        if z0 is None:
            start_on = torch.zeros_like(start_on)
        if start_on.any():
            y = torch.cat([z0[:, None].expand(-1, n_types, -1), goals], -1)  # (N, L, 2 D)
            m_s, cov_s = P.condition(mean, cov, P.observation(via, c.n_dims), y, c.via_sigma)
        if not start_on.all():
            m_g, cov_g = P.condition(
                mean, cov, P.observation(via[1:], c.n_dims), goals, c.via_sigma
            )
        if start_on.all():
            means, cov_g = m_s, cov_s
        elif not start_on.any():
            means, cov_s = m_g, cov_g
        else:
            means = torch.where(start_on[..., None], m_s, m_g)
        phi = self._basis(n_steps, tau)  # (S, K)
        traj = P.trajectory(means, phi)  # (N, L, S, D)
        out = torch.einsum("nsl,nlsd->nsd", act, traj)
        if c.blend == "product":
            for i in torch.nonzero((act.amax(-1) < 1.0).any(-1)).flatten().tolist():
                cov_i = torch.where(start_on[i][:, None, None], cov_s, cov_g)
                covs = P.marginal_cov(cov_i, phi, c.via_sigma)  # (L, S, D, D)
                out[i] = P.blend(traj[i], covs, act[i], "product")
        return out

    # -- by movement type ----------------------------------------------------------------
    def goal_trajectory(
        self,
        movement: str,
        goal: Tensor,
        start: Tensor | None = None,
        n_steps: int | None = None,
        tau: float = 1.0,
    ) -> Tensor:
        """The mean of type ``movement``'s ProMP conditioned on a goal (and a start).

        Args:
            movement: a movement type of the fit (:attr:`movement_types`).
            goal: (D,) or (M, D) goals in the normalised space, the via-point at the last step.
            start: (D,) or (M, D) starts (the via-point at step 0), or None: no start via-point.
            n_steps: steps of the result (default T).
            tau: time scaling (> 0).

        Returns:
            (M, n_steps, D) mean trajectories (normalised space).

        Raises:
            ConfigError: an unknown movement type (key ``movement``, lists the fitted ones).
        """
        self._require_fitted()
        k = self._type_index(movement)
        check_positive("tau", tau)
        n = self.config.n_steps if n_steps is None else int(n_steps)
        check_int("n_steps", n, 2)
        g = torch.atleast_2d(goal).double()
        if g.shape[-1] != self.config.n_dims:
            raise DataError(f"goal must have D = {self.config.n_dims} values, got {g.shape[-1]}")
        act = torch.zeros(
            g.shape[0], n, len(self.movement_types), dtype=torch.float64, device=g.device
        )
        act[..., k] = 1.0
        z0 = None if start is None else torch.atleast_2d(start).double().expand_as(g)
        goals = g[:, None].expand(-1, act.shape[-1], -1)
        start_on = torch.full(act[:, 0].shape, z0 is not None, device=g.device)
        out = self._rollout(z0, start_on, goals, act, n, tau)
        return out.to(goal.dtype)

    def library_promp(self, movement: str) -> Any:
        """The fitted type ``movement`` as a ``movement_primitives.promp.ProMP`` (same layout)."""
        from movement_primitives.promp import ProMP as LibraryProMP

        self._require_fitted()
        k = self._type_index(movement)
        lib = LibraryProMP(self.config.n_dims, self.config.n_basis)
        mean = self.mean[k].detach().double().cpu().numpy()
        return lib.from_weight_distribution(mean, self.cov[k].detach().double().cpu().numpy())


#: relative distance below which a step's weights are taken for one type's mean weights
_SAME_TOL = 1e-6


def _coefficients(wf: Tensor, means: Tensor) -> Tensor:
    """(S', D K) weights of one row, (L, D K) type means -> (S', L) least-squares coefficients.

    Solved over the types that some step equals (the first such type of each step), else over
    all L; the other types get 0. See :meth:`ProMP._activations`.
    """
    scale = wf.norm(dim=-1, keepdim=True) + means.norm(dim=-1).max()  # (S', 1)
    dist = torch.cdist(wf, means, compute_mode="donot_use_mm_for_euclid_dist")  # (S', L)
    same = dist <= _SAME_TOL * scale
    types = same.int().argmax(-1)[same.any(-1)].unique()  # the first equal type of each step
    if not types.numel():
        types = torch.arange(means.shape[0], device=means.device)
    c = torch.zeros(wf.shape[0], means.shape[0], dtype=wf.dtype, device=wf.device)
    c[:, types] = wf @ torch.linalg.pinv(means[types])
    return c


def _type_goals(act: Tensor, goals: Tensor) -> Tensor:
    """(N, S', L) activations, (N, S', D) goals -> (N, L, D): the goal where a type last peaks."""
    peak = act.amax(1, keepdim=True)
    steps = torch.arange(act.shape[1], device=act.device)[None, :, None]
    last = torch.where(act >= peak - 1e-9, steps, -1).amax(1)  # (N, L)
    return torch.gather(goals, 1, last[..., None].expand(-1, -1, goals.shape[-1]))
