"""The ProMP baseline: its math against a plain numpy ProMP and the library, goals, blending,
the train() path with MLflow and the artifact, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import make_demos
from vaedmp.errors import ConfigError, DataError, VaedmpError
from vaedmp.generalize.goal_change import change_goal, generate_goal
from vaedmp.generalize.switching import eta_ramp, switch_movement
from vaedmp.models.factory import build_model
from vaedmp.models.promp import ProMP, ProMPConfig

pytestmark = pytest.mark.usefixtures("one_thread")

T, D, K = 20, 3, 6
SIGMA = 1e-3  # via-point sigma of the small case
COV_REG = 1e-3


# ----------------------------------------------------------------- the independent reference
def ref_basis(s: np.ndarray, k: int) -> np.ndarray:
    """(S,) -> (S, K): normalised Gaussians at linspace(0, 1, K), h = -1 / (8 K^2 ln 0.7)."""
    c = np.linspace(0.0, 1.0, k)
    h = -1.0 / (8.0 * k * k * np.log(0.7))
    a = np.exp(-((s[:, None] - c[None]) ** 2) / (2 * h))
    return a / a.sum(1, keepdims=True)


def ref_psi(phi_t: np.ndarray, d: int) -> np.ndarray:
    """(K,) -> (D, D K): y_t[j] = sum_k phi_k w[j K + k]."""
    out = np.zeros((d, d * phi_t.size))
    for j in range(d):
        out[j, j * phi_t.size : (j + 1) * phi_t.size] = phi_t
    return out


def ref_fit(y: np.ndarray, k: int, reg: float) -> np.ndarray:
    """(N, T, D) -> (N, D K) ridge weights, one joint at a time."""
    phi = ref_basis(np.linspace(0, 1, y.shape[1]), k)
    a = np.linalg.inv(phi.T @ phi + reg * np.eye(k)) @ phi.T
    return np.stack([np.concatenate([a @ yi[:, j] for j in range(yi.shape[1])]) for yi in y])


def ref_condition(mu, sig, points, sigma):
    """Condition N(mu, sig) on [(phase, y)] with noise sigma^2 I (Paraschos et al., eq. 5-6)."""
    k = mu.size // D
    for s, y in points:
        h = ref_psi(ref_basis(np.array([s]), k)[0], D)
        gain = sig @ h.T @ np.linalg.inv(h @ sig @ h.T + sigma**2 * np.eye(D))
        mu = mu + gain @ (y - h @ mu)
        sig = sig - gain @ h @ sig
    return mu, sig


def ref_mean_traj(mu: np.ndarray, n: int) -> np.ndarray:
    phi = ref_basis(np.linspace(0, 1, n), mu.size // D)
    return np.stack([ref_psi(p, D) @ mu for p in phi])


# ----------------------------------------------------------------------------- the small case
def small():
    """Two movement types, 4 demonstrations each: (demos (N, T, D) float64, labels, model)."""
    d = make_demos(n_per_class=4, n_steps=T, n_dims=D, classes=("a", "b"))
    x = torch.tensor(d.values)
    m = ProMP(
        ProMPConfig(n_dims=D, n_steps=T, n_basis=K, cov_reg=COV_REG, via_sigma=SIGMA)
    ).double()
    m.fit_closed_form(x, d.labels)
    return x, list(d.labels), m


def ref_distribution(x: np.ndarray, labels, name: str):
    w = ref_fit(x[np.asarray(labels) == name], K, 1e-6)
    mu = w.mean(0)
    return mu, (w - mu).T @ (w - mu) / len(w) + COV_REG * np.eye(D * K)


def test_the_fit_is_the_library_basis_ridge_and_a_gaussian_per_type():
    from movement_primitives.promp import ProMP as Library

    x, labels, m = small()
    assert m.family == "promp" and not m.trainable and m.has_dynamics and m.joint_space
    assert m.movement_types == ["a", "b"]
    s = np.linspace(0, 1, T)
    lib1 = Library(1, K)  # the library's basis, read through its public API
    lib_phi = np.stack([lib1.trajectory_from_weights(s.copy(), e)[:, 0] for e in np.eye(K)], 1)
    np.testing.assert_allclose(ref_basis(s, K), lib_phi, atol=1e-12)
    lib_w = Library(D, K).weights(s.copy(), x[0].numpy(), lmbda=1e-6)
    np.testing.assert_allclose(ref_fit(x[:1].numpy(), K, 1e-6)[0], lib_w, atol=1e-8)
    for i, name in enumerate(("a", "b")):
        mu, sig = ref_distribution(x.numpy(), labels, name)
        np.testing.assert_allclose(m.mean[i].numpy(), mu, atol=1e-9)
        np.testing.assert_allclose(m.cov[i].numpy(), sig, atol=1e-9)
    # reconstruction: each demonstration's own weights through the basis
    recon = np.stack([ref_mean_traj(w, T) for w in ref_fit(x.numpy(), K, 1e-6)])
    np.testing.assert_allclose(m.reconstruct(x).numpy(), recon, atol=1e-9)


def test_generation_conditions_the_type_on_start_and_goal_like_the_reference_and_library():
    x, labels, m = small()
    gen = m.generate(x).x.numpy()
    for i in (0, 5):
        mu, sig = ref_distribution(x.numpy(), labels, labels[i])
        y = x[i].numpy()
        mu_c, _ = ref_condition(mu, sig, [(0.0, y[0]), (1.0, y[-1])], SIGMA)
        np.testing.assert_allclose(gen[i], ref_mean_traj(mu_c, T), atol=1e-8)
        lib = m.library_promp(labels[i])
        for s, y_s in ((0.0, y[0]), (1.0, y[-1])):
            lib = lib.condition_position(y_s, SIGMA**2 * np.eye(D), t=s)
        np.testing.assert_allclose(gen[i], lib.mean_trajectory(np.linspace(0, 1, T)), atol=1e-8)
        assert np.abs(gen[i, 0] - y[0]).max() < 1e-3 and np.abs(gen[i, -1] - y[-1]).max() < 1e-3
    # a held-out demonstration is recognised as the type whose weights it most likely has
    near = x + 0.01 * torch.sin(torch.arange(T, dtype=x.dtype))[None, :, None]
    assert m.types_of(near).tolist() == [0] * 4 + [1] * 4


def test_a_new_goal_is_where_the_mean_ends_and_tau_slows_the_same_path():
    x, labels, m = small()
    goal = x[:, -1] + torch.tensor([0.4, -0.3, 0.2], dtype=x.dtype)
    r = change_goal(m, x, goal)
    assert r.x.shape == (8, T, D)
    assert (r.x[:, -1] - goal).abs().max() < 1e-3 and (r.x[:, 0] - x[:, 0]).abs().max() < 1e-3
    mu, sig = ref_distribution(x.numpy(), labels, "b")
    mu_c, _ = ref_condition(mu, sig, [(0.0, x[5, 0].numpy()), (1.0, goal[5].numpy())], SIGMA)
    np.testing.assert_allclose(r.x[5].numpy(), ref_mean_traj(mu_c, T), atol=1e-8)
    # by name: the same conditioning; without a start only the goal is a via-point
    by_name = m.goal_trajectory("b", goal[5], start=x[5, 0])
    torch.testing.assert_close(by_name[0], r.x[5])
    free = m.goal_trajectory("b", goal[5])[0]
    assert (free[-1] - goal[5]).abs().max() < 1e-3 and (free[0] - x[5, 0]).abs().max() > 1e-3
    slow = m.rollout_latent(x[:, 0], x[:, 0] * 0, goal, m.forcing_weights(x), 2 * T - 1, tau=2.0)
    torch.testing.assert_close(slow[:, ::2], r.x)


def test_goal_changing_in_radians_reaches_the_goal(tiny_demos):
    m = build_model("promp", n_dims=tiny_demos.n_dims, n_steps=tiny_demos.n_steps, n_basis=8)
    m.fit_closed_form(torch.tensor(tiny_demos.normalised(), dtype=torch.float32), tiny_demos.labels)
    goal = tiny_demos.values[4, -1] + 0.1
    g = generate_goal(m, tiny_demos, goal, movement="b")
    assert np.abs(g.x[0, -1] - goal).max() < 1e-3
    assert g.meta["movement"] == "b"


def ref_product(means, covs, act):
    """(L, D) means, (L, D, D) covariances, (L,) activations -> the product-of-Gaussians mean."""
    prec = [a * np.linalg.inv(c) for a, c in zip(act, covs)]
    return np.linalg.solve(sum(prec), sum(p @ mu for p, mu in zip(prec, means)))


@pytest.mark.parametrize("blend", ["product", "mean"])
def test_switching_blends_the_two_types_step_by_step(blend):
    x, labels, m = small()
    m.config.blend = blend
    start, end = 6, 12
    r = switch_movement(m, x[:1], x[4:5], start, end).x[0].numpy()  # a -> b
    ya, yb = x[0].numpy(), x[4].numpy()
    mu_a, sig_a = ref_condition(
        *ref_distribution(x.numpy(), labels, "a"), [(0.0, ya[0]), (1.0, ya[-1])], SIGMA
    )
    mu_b, sig_b = ref_condition(*ref_distribution(x.numpy(), labels, "b"), [(1.0, yb[-1])], SIGMA)
    eta_b = np.concatenate([[0.0], eta_ramp(T, start, end).double().numpy()])  # (T,) per step
    phi = ref_basis(np.linspace(0, 1, T), K)
    for t in range(T):
        psi = ref_psi(phi[t], D)
        means = [psi @ mu_a, psi @ mu_b]
        act = np.array([1.0 - eta_b[t], eta_b[t]])
        if blend == "mean" or act.max() == 1.0:
            want = act[0] * means[0] + act[1] * means[1]
        else:
            covs = [psi @ s @ psi.T + SIGMA**2 * np.eye(D) for s in (sig_a, sig_b)]
            want = ref_product(means, covs, act)
        np.testing.assert_allclose(r[t], want, atol=1e-7, err_msg=f"step {t}")
    assert np.abs(r[0] - ya[0]).max() < 1e-3 and np.abs(r[-1] - yb[-1]).max() < 1e-3


def test_train_tracks_saves_loads_and_records_the_promp(
    train_tiny, mlflow_uri, tiny_demos, tmp_path
):
    from vaedmp.train.runs import load_run

    cfg = {
        "name": "promp",
        "seed": 0,
        "model": {"family": "promp", "n_basis": 6},
        "data": {"source": "tiny", "l_sub": 5, "batch_size": 16, "val_fraction": 0.34},
        "trainer": {"max_epochs": 1, "anneal_epochs": 0},
        "tracking": {"record": False},
    }
    res = train_tiny(cfg)
    m = res.model
    assert m.fitted and m.movement_types == sorted(set(tiny_demos.labels))
    assert res.metrics["val/gen_mse"] > 0 and res.metrics["train/recon_mse"] > 0
    back = load_run(res.run_id, mlflow_uri, demos=tiny_demos)
    assert back.model.family == "promp" and back.model.movement_types == m.movement_types
    x = torch.tensor(back.demos.normalised(), dtype=torch.float32)
    torch.testing.assert_close(back.model.generate(x).x, m.generate(x).x)
    torch.testing.assert_close(back.model.types_of(x), m.types_of(x))
    # `vaedmp record`: the run's track in the comparison recording, as the model generates it
    from rerun.chunk import RrdReader

    from vaedmp.viz.compare import record_runs

    path = record_runs([back], tmp_path / "promp.rrd", indices=[0, 3])
    ents = {c.entity_path for c in RrdReader(path).stream().to_chunks()}
    assert "/error/promp/mean" in ents and "/joints/j1/d3/promp" in ents


def test_bad_input_gets_one_line_naming_the_key():
    x, _, m = small()
    with pytest.raises(ConfigError) as info:
        m.goal_trajectory("flying", x[0, -1])
    assert info.value.key == "movement" and "'a'" in str(info.value)
    for key, value in (("n_basis", 1), ("blend", "max"), ("via_sigma", 0.0), ("cov_reg", -1.0)):
        with pytest.raises(ConfigError) as info:
            build_model("promp", n_dims=D, n_steps=T, **{key: value})
        assert info.value.key == key and "\n" not in str(info.value)
    with pytest.raises(DataError, match="labels must name"):
        m.fit_closed_form(x, ["a"])
    with pytest.raises(DataError, match="combine the ProMP's movement-type mean weights"):
        m.rollout_latent(x[:, 0], x[:, 0], x[:, -1], torch.randn(8, K, D, dtype=x.dtype), T)
    with pytest.raises(DataError, match="convex combination"):
        m.rollout_latent(x[:, 0], x[:, 0], x[:, -1], 2 * m.forcing_weights(x), T)
    with pytest.raises(VaedmpError, match="not fitted"):
        build_model("promp", n_dims=D, n_steps=T).generate(x.float())


def test_the_experiments_fit_one_promp_per_type_or_one_for_all(tiny_demos):
    from vaedmp.experiments import training as T
    from vaedmp.train.ensemble import unsupported

    per_type = T.promp_for(tiny_demos, {"model": {"n_basis": 5}})
    assert per_type.movement_types == tiny_demos.classes and not per_type.training
    assert per_type.config.n_basis == 5
    one = T.promp_for(tiny_demos, {"model": {"n_basis": 5}}, per_type=False)
    assert one.movement_types == ["movement"] and one.mean.shape == (1, 5 * tiny_demos.n_dims)
    cfg = T.run_config("x", "reduced", family="promp")
    assert cfg["trainer"]["max_epochs"] == 1 and cfg["trainer"]["grad_clip"] is None
    assert "closed form" in unsupported(cfg)


def test_more_types_than_weights_generate_and_switch_like_the_types_alone():
    # one joint, a label per demonstration: 8 types' mean weights (D K = 5 each) are linearly
    # dependent, and reading the activations back from the weights by least squares over all
    # types gave no one-hot: generation (and so the training's validation) failed with "w must
    # be a convex combination of the ProMP's movement-type mean weights"
    rng = np.random.default_rng(1)
    t = np.linspace(0.0, 1.0, 30)
    x = torch.tensor(
        np.stack([a * np.sin(2 * np.pi * t + p) for a, p in rng.uniform(0.3, 3.0, (8, 2))]),
        dtype=torch.float32,
    )[:, :, None]  # (8, 30, 1)
    labels = [f"type{i}" for i in range(8)]

    def fitted(rows):
        m = ProMP(ProMPConfig(n_dims=1, n_steps=30, n_basis=5))
        m.fit_closed_form(x[rows], labels=[labels[i] for i in rows])
        return m

    every = fitted(list(range(8)))
    gen = every.generate(x).x
    for i in range(8):  # each type's Gaussian is fitted from its own demonstrations alone
        alone = fitted([i]).generate(x[i : i + 1]).x[0]
        torch.testing.assert_close(gen[i], alone, atol=1e-5, rtol=0)
    both = switch_movement(fitted([2, 5]), x[2:3], x[5:6], 6, 12).x
    torch.testing.assert_close(
        switch_movement(every, x[2:3], x[5:6], 6, 12).x, both, atol=1e-5, rtol=0
    )
