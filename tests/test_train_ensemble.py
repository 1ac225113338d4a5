"""Ensembles: K runs of one shape trained as one batched model equal K runs trained alone."""

from __future__ import annotations

import math

import mlflow
import pytest
import torch

from conftest import tiny_run_config
from vaedmp.errors import VaedmpError
from vaedmp.train.callbacks import NonFiniteLossError
from vaedmp.train.ensemble import shape_key, train_ensemble, train_members
from vaedmp.train.stacked_optim import StackedAdamW, adamw, clip_member_grads, fusable


def config(seed: int, epochs: int = 3, **trainer):
    cfg = tiny_run_config(epochs, anneal_epochs=2, **trainer)
    cfg["seed"] = seed
    cfg["data"]["seed"] = seed
    return cfg


def params(model) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


@pytest.mark.parametrize(
    "family",
    [
        "vae_dmp",
        pytest.param("ae_dmp_twin", marks=pytest.mark.slow),
        pytest.param("ae_dmp", marks=pytest.mark.slow),
    ],
)
def test_each_member_equals_its_run_alone(family, train_tiny, tiny_demos, mlflow_uri, tmp_path):
    model = None
    if family == "ae_dmp_twin":
        model = {"family": family, "latent_dim": 2, "hidden": 8, "h": 2, "n_basis": 5}
    elif family == "ae_dmp":  # the corruption noise and the whole-movement DMP path
        model = {"family": family, "latent_dim": 2, "hidden": 8, "hidden2": 4, "n_basis": 5}
    configs = []
    for seed, epochs, lr in ((0, 3, 3e-3), (1, 2, 1e-2)):  # own seed, epochs and lr
        cfg = config(seed, epochs, lr=lr)
        if model:
            cfg["model"] = dict(model)
        configs.append(cfg)
    alone = [train_tiny(cfg) for cfg in configs]
    together = train_ensemble(configs, tracking_uri=mlflow_uri, out_dir=tmp_path, demos=tiny_demos)
    for one, member in zip(alone, together):
        assert member.convergence["epochs"] == one.convergence["epochs"]
        for name, value in params(one.model).items():
            torch.testing.assert_close(
                params(member.model)[name], value, rtol=2e-4, atol=2e-5, msg=name
            )
        for key in ("train/loss", "val/recon_mse", "val/gen_mse"):
            assert member.metrics[key] == pytest.approx(one.metrics[key], rel=1e-3), key
    # the two members really differ (own seed, data order and learning rate)
    a, b = params(together[0].model), params(together[1].model)
    assert any(not torch.allclose(a[k], b[k]) for k in a)


def test_members_may_differ_in_the_loss_weights_and_scales(
    train_tiny, tiny_demos, mlflow_uri, tmp_path
):
    """The ablations' encoder KL weight 0 and unscaled w / eps train in one ensemble with the
    baseline, each member with its own value (a 0-dim buffer per member, not member 0's float),
    and a member that finishes first leaves the stack while the others go on."""
    base = config(0, 4)
    kl0 = config(1, 2)
    kl0["model"]["encoder_kl"] = 0.0
    unscaled = config(2, 3)
    unscaled["model"].update(w_scale=1.0, eps_scale=1.0)
    configs = [base, kl0, unscaled]
    assert len({shape_key(c) for c in configs}) == 1
    alone = [train_tiny(cfg) for cfg in configs]
    together = train_ensemble(configs, tracking_uri=mlflow_uri, out_dir=tmp_path, demos=tiny_demos)
    assert [r.convergence["epochs"] for r in together] == [4, 2, 3]
    for one, member in zip(alone, together):
        for name, value in params(one.model).items():
            torch.testing.assert_close(
                params(member.model)[name], value, rtol=2e-4, atol=2e-5, msg=name
            )
        assert member.metrics["train/loss"] == pytest.approx(one.metrics["train/loss"], rel=1e-3)
    assert float(together[1].model.encoder_kl) == 0.0
    assert float(together[2].model.mlp_w.w_scale) == 1.0 == float(together[2].model.eps_scale)


def test_vae_dmp_members_may_differ_in_alpha(train_tiny, tiny_demos, mlflow_uri, tmp_path):
    """A sweep over the DMP's alpha batches its VAE-DMP trials: each member steps eq. (8) with
    its own alpha (and beta = alpha / 4, and w_scale = alpha beta), as its run alone does."""
    configs = []
    for seed, alpha in ((0, 8.0), (1, 4.0)):
        cfg = config(seed, 3)
        cfg["model"]["alpha"] = alpha
        configs.append(cfg)
    assert shape_key(configs[0]) == shape_key(configs[1])
    alone = [train_tiny(cfg) for cfg in configs]
    together = train_ensemble(configs, tracking_uri=mlflow_uri, out_dir=tmp_path, demos=tiny_demos)
    for one, member in zip(alone, together):
        for name, value in params(one.model).items():
            torch.testing.assert_close(
                params(member.model)[name], value, rtol=2e-4, atol=2e-5, msg=name
            )
        for key in ("train/loss", "val/recon_mse", "val/gen_mse"):
            assert member.metrics[key] == pytest.approx(one.metrics[key], rel=1e-3), key
    assert [r.model.dmp.alpha for r in together] == [8.0, 4.0]
    # the twin's loss rolls out in closed form (operators cached by alpha): alpha is its shape
    twin = [
        dict(c, model={"family": "ae_dmp_twin", "latent_dim": 2, "hidden": 8, "alpha": a})
        for c, a in zip(configs, (8.0, 4.0))
    ]
    assert shape_key(twin[0]) != shape_key(twin[1])


def test_members_are_their_own_mlflow_runs(tiny_demos, mlflow_uri, tmp_path):
    results = train_ensemble(
        [config(0, 2), config(1, 2)],
        tracking_uri=mlflow_uri,
        out_dir=tmp_path,
        demos=tiny_demos,
        run_names=["seed-0", "seed-1"],
        tags=[{"vaedmp.role": "r0"}, {"vaedmp.role": "r1"}],
    )
    client = mlflow.MlflowClient(mlflow_uri)
    for k, res in enumerate(results):
        run = client.get_run(res.run_id)
        assert run.info.status == "FINISHED" and run.info.run_name == f"seed-{k}"
        assert run.data.tags["vaedmp.role"] == f"r{k}"
        assert run.data.params["seed"] == str(k)
        history = client.get_metric_history(res.run_id, "train/loss")
        assert len(history) == 2 and history[0].value != history[1].value
        # sent in one batch at the end, each epoch keeps its own step
        assert history[0].step < history[1].step
        assert "val/gen_mse" in run.data.metrics
        files = {a.path for a in client.list_artifacts(res.run_id)}
        assert "model.pt" in files and "config.yaml" in files
    assert results[0].run_id != results[1].run_id


def test_a_member_with_a_nan_loss_fails_alone(tiny_demos, mlflow_uri, tmp_path):
    good, bad = config(0, 2), config(1, 2, lr=1e12, grad_clip=None)
    with pytest.raises(NonFiniteLossError, match="training loss is"):
        train_ensemble([good, bad], tracking_uri=mlflow_uri, out_dir=tmp_path, demos=tiny_demos)
    client = mlflow.MlflowClient(mlflow_uri)
    runs = client.search_runs([client.get_experiment_by_name("test").experiment_id])
    status = {r.data.params["seed"]: r.info.status for r in runs}
    assert status == {"0": "FINISHED", "1": "FAILED"}


class Stop(Exception):
    """What a sweep's pruner raises in a member's epoch hook."""


def test_a_member_whose_epoch_hook_raises_ends_there_and_the_others_train_on(
    train_tiny, tiny_demos, mlflow_uri, tmp_path
):
    """The hook sees each validation epoch (0-based) with its metrics; raising ends that member
    alone, which is what the batched sweep's pruning does. The runs nest under one parent."""
    client = mlflow.MlflowClient(mlflow_uri)
    exp = client.get_experiment_by_name("test") or client.create_experiment("test")
    exp_id = exp if isinstance(exp, str) else exp.experiment_id
    parent = client.create_run(exp_id, run_name="parent").info.run_id
    seen: list[tuple[int, float]] = []

    def watch(epoch, metrics):
        seen.append((epoch, metrics["val/loss"]))

    def stop_at_1(epoch, metrics):
        if epoch == 1:
            raise Stop(f"stopped at epoch {epoch}")

    configs = [config(0, 4), config(1, 4)]
    outcomes = train_members(
        configs,
        tracking_uri=mlflow_uri,
        out_dir=tmp_path,
        demos=tiny_demos,
        parent_run_id=parent,
        on_epoch=[watch, stop_at_1],
    )
    assert isinstance(outcomes[1], Stop) and str(outcomes[1]) == "stopped at epoch 1"
    assert [epoch for epoch, _ in seen] == [0, 1, 2, 3]  # every validation epoch, in order
    # the member that went on is what it would be alone: the stopped one left it untouched
    alone = train_tiny(configs[0])
    assert outcomes[0].metrics["val/gen_mse"] == pytest.approx(
        alone.metrics["val/gen_mse"], rel=1e-3
    )
    runs = client.search_runs([exp_id], filter_string=f"tags.mlflow.parentRunId = '{parent}'")
    status = {r.data.params["seed"]: r.info.status for r in runs}
    assert status == {"0": "FINISHED", "1": "FAILED"}
    stopped = next(r for r in runs if r.data.params["seed"] == "1")
    assert len(client.get_metric_history(stopped.info.run_id, "train/loss")) == 2


def test_members_must_share_the_model_shape(tiny_demos, tmp_path):
    other = config(1)
    other["model"]["hidden"] = 2 * config(0)["model"]["hidden"]
    assert shape_key(config(0)) == shape_key(config(1, lr=1e-2))
    assert shape_key(config(0)) != shape_key(other)
    with pytest.raises(VaedmpError, match="differ only in seed"):
        train_ensemble(
            [config(0), other],
            tracking_uri=f"sqlite:///{tmp_path / 'm.db'}",
            out_dir=tmp_path,
            demos=tiny_demos,
        )


def test_the_joint_space_dmp_is_refused_with_the_reason(tiny_demos, tmp_path):
    cfg = config(0)
    cfg["model"] = {"family": "joint_dmp", "n_basis": 5}
    cfg["trainer"].update(grad_clip=None, max_epochs=1, anneal_epochs=0)
    with pytest.raises(VaedmpError, match="closed form"):
        train_ensemble([cfg], tracking_uri=None, out_dir=tmp_path, demos=tiny_demos)


@pytest.mark.parametrize(
    "lr, wd",
    [
        ([1e-3, 3e-2, 0.1], [0.0, 0.01, 0.5]),  # every member its own: one update per member
        ([1e-2] * 3, [0.1] * 3),  # shared: one update of the stacked tensors
        ([1e-2, 1e-3, 1e-2], [0.1, 0.0, 0.1]),  # members 0 and 2 share theirs
    ],
)
def test_stacked_adamw_is_the_single_model_adamw_per_member(lr, wd):
    """Member k's slice steps as train()'s optimiser (adamw) of member k alone."""
    torch.manual_seed(0)
    lr, wd = torch.tensor(lr), torch.tensor(wd)
    stacked = torch.randn(3, 4, 5, requires_grad=True)
    alone = [stacked[k].detach().clone().requires_grad_() for k in range(3)]
    opts = [adamw([p], lr=float(lr[k]), weight_decay=float(wd[k])) for k, p in enumerate(alone)]
    ours = StackedAdamW([stacked], lr=lr, weight_decay=wd)
    for _ in range(5):
        grad = torch.randn(3, 4, 5)
        stacked.grad = grad.clone()
        ours.step()
        for k, (p, opt) in enumerate(zip(alone, opts)):
            p.grad = grad[k].clone()
            opt.step()
    for k in range(3):
        torch.testing.assert_close(stacked[k].detach(), alone[k].detach(), rtol=1e-5, atol=1e-7)


def test_stacked_adamw_keeps_the_rows_of_the_members_that_stay():
    """After member 1 leaves (keep([0, 2])), members 0 and 2 step on as torch's AdamW."""
    torch.manual_seed(2)
    lr, wd = torch.tensor([1e-3, 3e-2, 0.1]), torch.tensor([0.0, 0.01, 0.5])
    stacked = torch.randn(3, 4, requires_grad=True)
    alone = [stacked[k].detach().clone().requires_grad_() for k in range(3)]
    opts = [adamw([p], lr=float(lr[k]), weight_decay=float(wd[k])) for k, p in enumerate(alone)]
    ours = StackedAdamW([stacked], lr=lr, weight_decay=wd)
    rows = [0, 1, 2]
    for step in range(6):
        if step == 3:
            rows = [0, 2]
            stacked = stacked.detach()[rows].clone().requires_grad_(True)
            ours.keep(rows, [stacked])
        grad = torch.randn(len(rows), 4)
        stacked.grad = grad.clone()
        ours.step()
        for i, k in enumerate(rows):
            alone[k].grad = grad[i].clone()
            opts[k].step()
    for i, k in enumerate(rows):
        torch.testing.assert_close(stacked[i].detach(), alone[k].detach(), rtol=1e-5, atol=1e-7)


def test_stacked_adamw_skips_a_parameter_without_gradient_as_torch_does():
    """A parameter no loss term reaches (grad None: the latent DMP's networks at l_sub = 1)
    is left alone -- no decay, no step -- and steps like torch's AdamW once a gradient comes."""
    torch.manual_seed(1)
    lr, wd = torch.tensor([1e-2, 3e-2]), torch.tensor([0.1, 0.2])
    used, unused = torch.randn(2, 3, requires_grad=True), torch.randn(2, 4, requires_grad=True)
    start = unused.detach().clone()
    alone = [
        (used[k].detach().clone().requires_grad_(), unused[k].detach().clone().requires_grad_())
        for k in range(2)
    ]
    opts = [
        adamw(list(pair), lr=float(lr[k]), weight_decay=float(wd[k]))
        for k, pair in enumerate(alone)
    ]
    ours = StackedAdamW([used, unused], lr=lr, weight_decay=wd)
    for step in range(6):
        g_used, g_unused = torch.randn(2, 3), torch.randn(2, 4)
        late = step >= 3  # the unused parameter gets gradients from the fourth step on
        used.grad, unused.grad = g_used.clone(), g_unused.clone() if late else None
        ours.step()
        for k, ((a, b), opt) in enumerate(zip(alone, opts)):
            a.grad, b.grad = g_used[k].clone(), g_unused[k].clone() if late else None
            opt.step()
        if step == 2:
            torch.testing.assert_close(unused.detach(), start)  # not decayed while unreached
    for k in range(2):
        torch.testing.assert_close(used[k].detach(), alone[k][0].detach(), rtol=1e-5, atol=1e-7)
        torch.testing.assert_close(unused[k].detach(), alone[k][1].detach(), rtol=1e-5, atol=1e-7)


def test_adamw_is_torch_adamw_fused_where_torch_has_the_kernel():
    """train()'s optimiser: the fused kernel on the CPU, torch's default on another device;
    the same AdamW arithmetic either way."""
    torch.manual_seed(3)
    p = torch.nn.Parameter(torch.randn(4, 5))
    q = torch.nn.Parameter(p.detach().clone())
    ours, torchs = (
        adamw([p], lr=1e-2, weight_decay=0.1),
        torch.optim.AdamW([q], 1e-2, weight_decay=0.1),
    )
    assert ours.defaults["fused"] is True and torchs.defaults["fused"] is None
    for _ in range(5):
        g = torch.randn(4, 5)
        p.grad, q.grad = g.clone(), g.clone()
        ours.step()
        torchs.step()
    torch.testing.assert_close(p.detach(), q.detach(), rtol=1e-5, atol=1e-7)
    off = torch.nn.Parameter(torch.empty(3, device="meta"))
    assert not fusable([off]) and adamw([off], lr=1e-3, weight_decay=0.0).defaults["fused"] is None


def test_train_steps_with_the_fused_adamw(tiny_demos, tmp_path):
    """The LightningModule's optimiser is :func:`adamw`'s (fused on the CPU)."""
    from vaedmp.train.api import build_datamodule, build_model_for, build_module
    from vaedmp.train.config import from_dict

    cfg = from_dict(config(0))
    dm = build_datamodule(cfg, demos=tiny_demos)
    module = build_module(cfg, build_model_for(cfg, dm), dm)
    opt = module.configure_optimizers()
    assert isinstance(opt, torch.optim.AdamW) and opt.defaults["fused"] is True
    assert opt.defaults["lr"] == cfg.trainer.lr


def test_gradient_clipping_is_per_member():
    torch.manual_seed(1)
    a = torch.randn(2, 3, requires_grad=True)
    b = torch.randn(2, 4, requires_grad=True)
    a.grad, b.grad = torch.randn(2, 3) * 10, torch.randn(2, 4) * 10
    single = [(a.grad[k].clone(), b.grad[k].clone()) for k in range(2)]
    norms = clip_member_grads([a, b], torch.tensor([1.0, math.inf]))
    for k, (ga, gb) in enumerate(single):
        assert float(norms[k]) == pytest.approx(float(torch.cat([ga, gb]).norm()), rel=1e-6)
    torch.testing.assert_close(torch.cat([a.grad[0], b.grad[0]]).norm(), torch.tensor(1.0))
    torch.testing.assert_close(a.grad[1], single[1][0])  # no limit: untouched
