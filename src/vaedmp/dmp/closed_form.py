"""Closed-form solutions of the DMP's linear recurrence (eq. 9): dense and chunked.

Per dimension the transition of eq. (8) is ``s_{t+1} = A s_t + c u_t`` with ``s = (z, z_dot)``,
A of eq. (10), ``c = [dt, 1]^T dt / tau^2`` and the scalar drive
``u_t = alpha beta z_goal_t + f_t + eps_t`` (eq. 11), so ``s_t = A^t s_0 + sum_{k<t} A^{t-1-k} c u_k``.

* :func:`rollout_dense` -- one product with the (T+2, 2T) operator of that sum: the fewest
  operations for short rollouts, but O(T^2) time and memory.
* :func:`rollout_chunked` -- the T states cut into chunks of C (state ``jC + l``, l < C, of
  chunk j). One batched product with the (C, 2C+2) chunk operator gives every chunk's
  zero-start response and its end state ``e_j`` at once; the chunk starts follow from the
  recurrence over the chunks ``S_{j+1} = A^C S_j + e_j`` (:func:`carry`, a small closed form
  itself, chunked again when there are many chunks); then every state is
  ``s_{jC+l} = A^l S_j + (zero-start response)_l``. O(T C) time and memory: linear in T.

Every operator is a pure function of its key (alpha, beta, tau, dt, sizes, dtype, device),
computed in float64 without a graph and cached read-only; the results never depend on earlier
calls. Shapes: B batch, T steps, Z dims, m chunks, C chunk length.
"""

from __future__ import annotations

import functools

import torch
from torch import Tensor
from torch.nn import functional as F

# a recurrence over at most this many chunks is solved by one dense product (else chunked again)
CARRY_DENSE_MAX = 256
CARRY_CHUNK = 32
# from this many dims on the dense rollout multiplies time-major (no transposed copies)
TIME_MAJOR_MIN_DIMS = 16


def transition_values(alpha: float, beta: float, tau: float, dt: float) -> Tensor:
    """A of eq. (10), (2, 2) float64."""
    return torch.tensor(
        [
            [1.0 - dt * dt * alpha * beta / tau**2, dt - dt * dt * alpha / tau],
            [-dt * alpha * beta / tau**2, 1.0 - dt * alpha / tau],
        ],
        dtype=torch.float64,
    )


def matrix_powers(a: Tensor, n: int) -> Tensor:
    """(n, 2, 2) powers A^0 .. A^{n-1}, by doubling (log2(n) batched products, no step loop)."""
    p = torch.eye(a.shape[-1], device=a.device, dtype=a.dtype)[None]  # (1, 2, 2)
    while p.shape[0] < n:
        a_m = p[-1] @ a  # A^m for m = len(p)
        p = torch.cat([p, a_m[None] @ p], dim=0)  # A^0 .. A^{2m-1}
    return p[:n]


def _drive_vector(dt: float, tau: float) -> Tensor:
    """The vector c of b_t = c u_t (eq. 11), (2,) float64."""
    h = dt / tau**2
    return torch.tensor([dt * h, h], dtype=torch.float64)


def _lower_toeplitz(blocks: Tensor, n_out: int, n_in: int, shift: int) -> Tensor:
    """(n_out, n_in, ...) with entry [t, k] = blocks[t - shift - k] where t - shift - k >= 0, else 0."""
    lag = torch.arange(n_out)[:, None] - shift - torch.arange(n_in)[None, :]
    mask = (lag >= 0).to(blocks.dtype).reshape(n_out, n_in, *([1] * (blocks.dim() - 1)))
    return blocks[lag.clamp(min=0)] * mask


@functools.lru_cache(maxsize=256)
def free_forced(
    alpha: float, beta: float, tau: float, dt: float, n_steps: int, dtype: torch.dtype, device
) -> tuple[Tensor, Tensor]:
    """The free and forced parts of the rollout of T steps, cached, read-only.

    free: (2, 2, T) with free[i, j, t] = (A^t)_ij.
    forced: (2, T, T-1) with forced[i, t, k] = (A^{t-1-k} c)_i for k < t, else 0.
    """
    with torch.inference_mode(False), torch.no_grad():
        powers = matrix_powers(transition_values(alpha, beta, tau, dt), n_steps)  # (T, 2, 2)
        pc = powers @ _drive_vector(dt, tau)  # (T, 2) A^j c
        forced = _lower_toeplitz(pc, n_steps, n_steps - 1, 1)  # (T, T-1, 2)
        forced = forced.permute(2, 0, 1).contiguous()  # (2, T, T-1)
        free = powers.permute(1, 2, 0).contiguous()  # (2, 2, T)
        return free.to(device=device, dtype=dtype), forced.to(device=device, dtype=dtype)


@functools.lru_cache(maxsize=64)
def dense_operator(
    alpha: float, beta: float, tau: float, dt: float, n_steps: int, dtype: torch.dtype, device
) -> Tensor:
    """The (T+2, 2T) operator of :func:`rollout_dense`, cached, read-only.

    It maps [z0, z_dot0, z_goal, u_0 .. u_{T-2}] (u_k = f_k + eps_k) to
    [z_0 .. z_{T-1}, z_dot_0 .. z_dot_{T-1}].
    """
    free, forced = free_forced(alpha, beta, tau, dt, n_steps, torch.float64, torch.device("cpu"))
    with torch.inference_mode(False), torch.no_grad():
        n = n_steps
        cols = [
            free[:, 0].reshape(2 * n, 1),  # z0 -> (z_t, z_dot_t)
            free[:, 1].reshape(2 * n, 1),  # z_dot0
            alpha * beta * forced.sum(-1).reshape(2 * n, 1),  # a constant goal
            forced.reshape(2 * n, n - 1),  # u_k
        ]
        m = torch.cat(cols, dim=1)  # (2T, T+2)
        return m.T.contiguous().to(device=device, dtype=dtype)  # (T+2, 2T)


def rollout_dense(
    alpha, beta, tau, dt, z0, z_dot0, z_goal, u, velocity: bool = True
) -> tuple[Tensor, Tensor | None]:
    """z, z_dot (B, T, Z) from z0, z_dot0 (B, Z), a constant z_goal (B, Z) and u (B, T-1, Z).

    One matrix product with the operator; with ``velocity=False`` only its T position columns
    are used and z_dot is None. Few dims (Z < TIME_MAJOR_MIN_DIMS, latent spaces): the inputs
    folded to (B Z, T+2) @ (T+2, 2T); many dims (joint spaces): the time-major batched product
    (T, T-1) @ (B, T-1, Z) on the tensors as they are (no transposed copies).
    """
    b, n, d = u.shape[0], u.shape[1] + 1, u.shape[2]
    op = dense_operator(alpha, beta, tau, dt, n, z0.dtype, z0.device)  # (T+2, 2T)
    inputs = torch.cat([z0[:, None], z_dot0[:, None], z_goal[:, None], u], dim=1)  # (B, T+2, Z)
    if d >= TIME_MAJOR_MIN_DIMS:
        op_t = op.T[: 2 * n if velocity else n]  # (2T or T, T+2)
        out = op_t.expand(b, -1, -1) @ inputs  # (B, 2T or T, Z)
        return out[:, :n], (out[:, n:] if velocity else None)
    inputs = inputs.transpose(1, 2).reshape(b * d, n + 2)
    out = (inputs @ (op if velocity else op[:, :n])).view(b, d, -1)  # one folded product
    z = out[..., :n].transpose(1, 2)
    return z, (out[..., n:].transpose(1, 2) if velocity else None)


@functools.lru_cache(maxsize=64)
def chunk_operators(
    alpha: float, beta: float, tau: float, dt: float, chunk: int, dtype: torch.dtype, device
) -> tuple[Tensor, Tensor, Tensor]:
    """The chunk operators of :func:`rollout_chunked`, cached, read-only.

    Row k of the first two is the drive u_{jC+k} of chunk j (k < C); their columns:
    z_end: (C, C+2), the zero-start positions z_{jC+l} (l < C), then the end state
        (z, z_dot)_{(j+1)C} = e_j.
    z_dot: (C, C), the zero-start velocities z_dot_{jC+l}.
    free: (2, 2C) with free[i, (comp, l)] = (A^l)_{comp, i}: the start state's part.
    """
    c = chunk
    with torch.inference_mode(False), torch.no_grad():
        powers = matrix_powers(transition_values(alpha, beta, tau, dt), c + 1)  # A^0 .. A^C
        pc = powers @ _drive_vector(dt, tau)  # (C+1, 2)
        local = _lower_toeplitz(pc, c, c, 1)  # (C, C, 2): [l, k] = A^{l-1-k} c
        end = pc[:c].flip(0)  # (C, 2): [k] = A^{C-1-k} c
        z_end = torch.cat([local[..., 0].T, end], dim=1)  # (C, C+2)
        free = powers[:c].permute(2, 1, 0).reshape(2, 2 * c)
        out = (z_end, local[..., 1].T.contiguous(), free)
        return tuple(t.to(device=device, dtype=dtype) for t in out)


@functools.lru_cache(maxsize=64)
def _carry_operators(
    alpha, beta, tau, dt, stride: int, n_out: int, chunk: int, dtype, device
) -> tuple[Tensor, Tensor, Tensor]:
    """Operators of :func:`carry` for M = A^stride, cached, read-only.

    dense: (2 n_out, 2 n_out) from [x_0, e_0 .. e_{n-2}] to [x_0 .. x_{n-1}] (n = n_out).
    local: (2 chunk, 2 chunk + 2) from a chunk's inputs e to its zero-start states and end.
    free: (2, 2 chunk) with free[i, (l, comp)] = (M^l)_{comp, i}.
    """
    with torch.inference_mode(False), torch.no_grad():
        m = torch.linalg.matrix_power(transition_values(alpha, beta, tau, dt), stride)
        powers = matrix_powers(m, max(n_out, chunk + 1))  # (n, 2, 2) M^0 ..
        blocks = _lower_toeplitz(powers[:n_out], n_out, n_out, 0)  # [j, q] = M^{j-q}
        dense = blocks.permute(1, 3, 0, 2).reshape(2 * n_out, 2 * n_out)
        local = _lower_toeplitz(powers[:chunk], chunk, chunk, 1)  # [l, k] = M^{l-1-k}
        local = local.permute(1, 3, 0, 2).reshape(2 * chunk, 2 * chunk)
        end = powers[:chunk].flip(0).permute(0, 2, 1).reshape(2 * chunk, 2)  # M^{C-1-k}
        free = powers[:chunk].permute(2, 0, 1).reshape(2, 2 * chunk)
        out = (torch.cat([local, end], dim=1), free, dense)
        return tuple(t.to(device=device, dtype=dtype) for t in out)


def carry(key: tuple, stride: int, x0: Tensor, e: Tensor) -> Tensor:
    """Solve x_{j+1} = M x_j + e_j, M = A^stride, for x_0 .. x_{m-1} (A from ``key``).

    Args:
        key: (alpha, beta, tau, dt) of A.
        stride: the power of A per step of this recurrence.
        x0: (R, 2) start.
        e: (R, m-1, 2) inputs.

    Returns:
        (R, m, 2). One dense product for m <= CARRY_DENSE_MAX, else chunks of CARRY_CHUNK
        with the chunk starts from this function again (stride times CARRY_CHUNK).
    """
    r, m = x0.shape[0], e.shape[1] + 1
    if m <= CARRY_DENSE_MAX:
        _, _, dense = _carry_operators(*key, stride, m, 1, x0.dtype, x0.device)
        return (torch.cat([x0[:, None], e], dim=1).reshape(r, 2 * m) @ dense).view(r, m, 2)
    c = CARRY_CHUNK
    n_chunks = -(-m // c)
    local, free, _ = _carry_operators(*key, stride, 1, c, x0.dtype, x0.device)
    inputs = F.pad(e, (0, 0, 0, n_chunks * c - (m - 1))).reshape(r * n_chunks, 2 * c)
    resp = inputs @ local  # (R m', 2C+2) zero-start states and end of every chunk
    ends = resp[:, 2 * c :].view(r, n_chunks, 2)[:, :-1]
    starts = carry(key, stride * c, x0, ends).reshape(r * n_chunks, 2)  # (R m', 2)
    states = torch.addmm(resp[:, : 2 * c], starts, free)  # (R m', 2C) in (l, comp) order
    return states.view(r, n_chunks * c, 2)[:, :m]


def rollout_chunked(
    alpha, beta, tau, dt, z0, z_dot0, u, chunk: int, velocity: bool = True
) -> tuple[Tensor, Tensor | None]:
    """z, z_dot (B, T, Z) from z0, z_dot0 (B, Z) and the whole drive u (B, T-1, Z) (goal in it).

    With m = ceil(T / C) chunks: U (B Z m, C) the drive of every chunk (zero past T-1),
    [R_z, E] = U @ z_end (zero-start positions and chunk ends), S = carry(...) the chunk
    starts, z = R_z + S @ free_z and z_dot = U @ z_dot + S @ free_zd (one addmm each; skipped,
    and z_dot None, for ``velocity=False``).
    """
    b, n, d = u.shape
    c, m = chunk, -(-(n + 1) // chunk)
    w_z, w_zd, free = chunk_operators(alpha, beta, tau, dt, c, z0.dtype, z0.device)
    drive = F.pad(u.transpose(1, 2), (0, m * c - n)).reshape(b * d * m, c)  # (B Z m, C)
    r_z, ends = (drive @ w_z).split([c, 2], dim=1)
    s0 = torch.stack([z0, z_dot0], dim=-1).reshape(b * d, 2)
    starts = carry((alpha, beta, tau, dt), c, s0, ends.view(b * d, m, 2)[:, :-1])
    starts = starts.reshape(b * d * m, 2)
    z = torch.addmm(r_z, starts, free[:, :c]).view(b, d, m * c)[..., : n + 1].transpose(1, 2)
    if not velocity:
        return z, None
    z_dot = torch.addmm(drive @ w_zd, starts, free[:, c:]).view(b, d, m * c)[..., : n + 1]
    return z, z_dot.transpose(1, 2)
