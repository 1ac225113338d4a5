"""An independent, from-scratch VAE-DMP training step in plain torch (no vaedmp imports).

The reference the training benchmarks measure the project against: the loss of eq. (21) on
subsequences of l_sub steps, written directly from the paper with the project's choices (the
time basis of eq. 3 with width = the spacing of the centres, goal scaling "none", critical
damping beta = alpha / 4, tau = 1, the forcing weights and the system noise scaled by
alpha beta, the initial velocity from the first two encoded means, sigma^2 = (W h + b)^2 +
floor^2, a residual transition g, the encoder KL term weighted 1). Written once, without
looking at the project's model code paths beyond the parameter names it loads, so that a
difference in speed or in value shows.

    ref = ReferenceVAEDMP(n_dims=50, n_steps=70, latent=5, hidden=200, h=10, n_basis=50)
    loss = ref.loss(x, t, demo, demo_index, z_noise, eps_noise, c)

``load_project_state(state_dict)`` copies the weights of a project ``VAEDMP`` (same sizes) in.
Shapes: B batch, L steps, T demonstration steps, D joints, Z latent, K basis, H hidden.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

LOG_2PI = math.log(2.0 * math.pi)


class GaussianNet(nn.Module):
    """x -> ReLU(H) -> (mean, log sigma), sigma^2 = (W h + b)^2 + floor^2 (eq. 12, 13)."""

    def __init__(self, n_in: int, hidden: int, n_out: int, floor: float = 1e-4):
        super().__init__()
        self.inp, self.mean, self.sigma = (
            nn.Linear(n_in, hidden),
            nn.Linear(hidden, n_out),
            nn.Linear(hidden, n_out),
        )
        self.floor_sq = floor**2

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        h = torch.relu(self.inp(x))
        return self.mean(h), 0.5 * torch.log(self.sigma(h) ** 2 + self.floor_sq)


class ReferenceVAEDMP(nn.Module):
    """VAE-DMP of sec. II-C..E with the sizes of the paper's humanoid set-up by default."""

    def __init__(self, n_dims=50, n_steps=70, latent=5, hidden=200, h=10, n_basis=50, g_hidden=32):
        super().__init__()
        d, z, k = n_dims, latent, n_basis
        self.z, self.k, self.n_steps = z, k, n_steps
        self.alpha = 25.0
        self.beta = self.alpha / 4.0
        self.dt = 1.0 / (n_steps - 1)
        self.encoder = GaussianNet(d, hidden, z)
        self.g_in, self.g_out = nn.Linear(z, g_hidden), nn.Linear(g_hidden, z)
        self.dec_in, self.dec_out = nn.Linear(z, hidden), nn.Linear(hidden, d)
        self.dec_log_sigma = nn.Parameter(torch.full((d,), math.log(0.1)))
        self.noise_net = GaussianNet(d + z, hidden, z)
        self.w_eps = nn.Parameter(0.1 * torch.eye(z))
        self.g1, self.g2 = nn.Linear(d, h), nn.Linear(n_steps * h, k * z)
        s = torch.arange(n_steps, dtype=torch.float64) / (n_steps - 1)
        centres = torch.linspace(0.0, 1.0, k, dtype=torch.float64)
        psi = torch.exp(-0.5 * ((s[:, None] - centres) * (k - 1)) ** 2)  # (T, K), eq. (3)
        self.register_buffer("phi", (psi / psi.sum(-1, keepdim=True)).float())

    def g(self, z: Tensor) -> Tensor:
        return z + self.g_out(torch.relu(self.g_in(z)))

    def decode(self, z: Tensor) -> Tensor:
        return self.dec_out(torch.relu(self.dec_in(z)))

    def loglik(self, x: Tensor, mean: Tensor) -> Tensor:
        ls = self.dec_log_sigma
        return (-0.5 * ((x - mean) / ls.exp()) ** 2 - ls - 0.5 * LOG_2PI).sum(-1).mean()

    def weights(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, K, Z): MLP_w of eq. (22), scaled by alpha beta."""
        a = torch.softmax(self.g1(demos), dim=-1).flatten(1)
        return self.alpha * self.beta * self.g2(a).view(-1, self.k, self.z)

    def loss(self, x, t, demo, demo_index, z_noise, eps_noise, c: float) -> Tensor:
        """Eq. (21) on B subsequences x (B, L, D) at steps t (B, L) of demonstrations demo."""
        ab, dt = self.alpha * self.beta, self.dt
        mu, log_sigma = self.encoder(x)
        z = self.g(mu + log_sigma.exp() * z_noise)  # (B, L, Z) samples of q, then g
        kl_z = (
            (-log_sigma - 0.5 * (LOG_2PI + 1)).sum(-1).mean(),
            (-0.5 * (LOG_2PI + mu**2 + (2 * log_sigma).exp())).sum(-1).mean(),
        )
        unique, inverse = torch.unique(demo_index, return_inverse=True)
        first = torch.zeros_like(unique).scatter_(0, inverse, torch.arange(len(inverse)))
        w = self.weights(demo[first])[inverse]  # (B, K, Z)
        goal = self.g(self.encoder(demo[:, -1])[0])  # (B, Z)
        f = torch.einsum("blk,bkz->blz", self.phi[t[:, :-1]], w)  # (B, L-1, Z), eq. (2)
        means = self.g(mu[:, :2])
        zt, zd = z[:, 0], (means[:, 1] - means[:, 0]) / dt
        states, m_eps, s_eps = [], [], []
        for j in range(x.shape[1] - 1):
            m, s = self.noise_net(torch.cat([x[:, j + 1], zt], -1))  # eq. (13)
            eps = ab * (m + s.exp() * eps_noise[:, j]) @ self.w_eps
            zd = zd + dt * (self.alpha * (self.beta * (goal - zt) - zd) + f[:, j] + eps)  # eq. (8)
            zt = zt + dt * zd
            states.append(zt)
            m_eps.append(m)
            s_eps.append(s)
        m_eps, s_eps = torch.stack(m_eps, 1), torch.stack(s_eps, 1)
        ll = self.loglik(x, self.decode(z)) + self.loglik(
            x[:, 1:], self.decode(torch.stack(states, 1))
        )
        log_q_eps = (-s_eps - 0.5 * (LOG_2PI + 1)).sum(-1).mean()
        log_p_eps = (-0.5 * (LOG_2PI + m_eps**2 + (2 * s_eps).exp())).sum(-1).mean()
        return -c * ll + (log_q_eps - c * log_p_eps) + (kl_z[0] - c * kl_z[1])

    def load_project_state(self, state: dict[str, Tensor]) -> None:
        """Copy in the weights of a project VAEDMP of the same sizes (by its parameter names)."""
        names = {
            "encoder.inp": "encoder.trunk.0",
            "encoder.mean": "encoder.mean",
            "encoder.sigma": "encoder.sigma",
            "g_in": "g.mlp.net.0",
            "g_out": "g.mlp.net.2",
            "dec_in": "decoder.mean.net.0",
            "dec_out": "decoder.mean.net.2",
            "noise_net.inp": "noise_net.trunk.0",
            "noise_net.mean": "noise_net.mean",
            "noise_net.sigma": "noise_net.sigma",
            "g1": "mlp_w.g1",
            "g2": "mlp_w.g2",
        }
        mine = {f"{a}.{p}": state[f"{b}.{p}"] for a, b in names.items() for p in ("weight", "bias")}
        mine["dec_log_sigma"] = state["decoder.log_sigma"]
        mine["w_eps"] = state["w_eps"]
        missing = set(self.state_dict()) - set(mine) - {"phi"}
        if missing:
            raise KeyError(f"no project weights for {sorted(missing)}")
        with torch.no_grad():
            for name, value in mine.items():
                self.get_parameter(name).copy_(value)


def train_step(
    model: ReferenceVAEDMP, opt: torch.optim.Optimizer, batch: dict, c: float, clip: float
):
    """One AdamW step with gradient-norm clipping; the noise drawn here (global generator)."""
    x = batch["x"]
    b, n, z = x.shape[0], x.shape[1], model.z
    z_noise, eps_noise = torch.randn(b, n, z), torch.randn(b, n - 1, z)
    loss = model.loss(x, batch["t"], batch["demo"], batch["demo_index"], z_noise, eps_noise, c)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
    opt.step()
    return loss.detach()
