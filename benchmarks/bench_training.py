"""Training speed: epochs of the paper's humanoid set-up (configs/humanoid_5d.yaml: VAE-DMP
5D, 200 hidden, K = 50, l_sub = 10, batch 64), three ways over the same batches:

1. the independent reference: a from-scratch plain-torch VAE-DMP (``reference_vae_dmp.py``, no
   project imports; a test checks that its loss equals the project model's), its own loop;
2. the project's model in a minimal plain-torch loop (same optimiser and clipping);
3. the project's model under the Lightning Trainer exactly as ``train()`` configures it
   (annealing, NaN guard, last.ckpt every epoch; no MLflow);
4. a diagnosis, no target: the same Trainer without the checkpoint of every epoch, to show
   what share of Lightning's overhead that checkpoint is.

Targets: project plain loop <= 1.2x the reference; Lightning <= 1.1x the project's plain loop.
With CUDA present, the same three are timed on the GPU too.

    .venv/bin/python benchmarks/bench_training.py [--epochs 3] [--config configs/humanoid_5d.yaml]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import print_table, verdict, write_results
from reference_vae_dmp import ReferenceVAEDMP
from reference_vae_dmp import train_step as reference_step

ROOT = Path(__file__).resolve().parents[1]


#: the diagnostic row: Lightning as train() runs it, without the checkpoint of every epoch
NO_CHECKPOINT = "Lightning, no epoch checkpoint"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "humanoid_5d.yaml"))
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--device", default="auto", help="cpu, cuda, or auto (both if CUDA is there)")
    args = ap.parse_args(argv)

    import torch

    from vaedmp.train.api import build_datamodule
    from vaedmp.train.config import load_config

    over = [f"trainer.max_epochs={args.epochs}", "tracking.enabled=false"]
    if args.threads:
        over.append(f"trainer.num_threads={args.threads}")
    cfg = load_config(args.config, over)
    torch.set_num_threads(cfg.trainer.num_threads or 1)  # train()'s default: one thread
    dm = build_datamodule(cfg)
    steps = len(dm.train_dataloader())

    loader = dm.train_dataloader()
    batches = [b for epoch in range(args.epochs) for b in _epoch(loader, epoch)]
    devices = ["cpu"]
    if args.device in ("cuda", "auto") and torch.cuda.is_available():
        devices = ["cuda"] if args.device == "cuda" else ["cpu", "cuda"]
    rows: list[dict] = []
    for device in devices:
        rows += _measure(cfg, dm, batches, steps, args.epochs, device)
    print_table(
        rows,
        f"training epoch, {Path(args.config).stem}, {args.epochs} epochs, "
        f"{torch.get_num_threads()} threads",
    )
    for device in devices:
        t = {r["loop"]: r["ms/step"] for r in rows if r["device"] == device}
        ratio_ref = t["project plain loop"] / t["reference (plain torch)"]
        ratio_pl = t["Lightning (train())"] / t["project plain loop"]
        verdict(f"training_vs_reference_{device}", f"{ratio_ref:.2f}x", "<= 1.2x", ratio_ref <= 1.2)
        verdict(f"training_lightning_{device}", f"{ratio_pl:.2f}x", "<= 1.1x", ratio_pl <= 1.1)
    if not args.no_write:
        write_results("training", rows)
    return 0


def _epoch(loader, epoch: int):
    loader.sampler.set_epoch(epoch)
    return list(loader)


def _sync(device: str) -> None:
    import torch

    if device == "cuda":
        torch.cuda.synchronize()


def _measure(cfg, dm, batches, steps: int, epochs: int, device: str) -> list[dict]:
    """ms/step of the reference, the project's plain loop and Lightning on ``device``."""
    import torch

    from vaedmp.train.api import build_model_for

    t = cfg.trainer
    n = len(batches)
    anneal = [min(1.0, 0.01 + (i // steps) / max(t.anneal_epochs, 1)) for i in range(n)]
    on_device = [b.to(device) for b in batches]

    torch.manual_seed(cfg.seed)
    model = build_model_for(cfg, dm).to(device)
    ref = ReferenceVAEDMP(
        n_dims=dm.n_dims,
        n_steps=dm.n_steps,
        latent=model.config.latent_dim,
        hidden=model.config.hidden,
        h=model.config.h,
        n_basis=model.config.n_basis,
        g_hidden=model.config.g_hidden,
    ).to(device)
    ref.load_project_state(model.state_dict())
    opt = torch.optim.AdamW(ref.parameters(), lr=t.lr, weight_decay=t.weight_decay)
    plain_dicts = [b.__dict__ for b in on_device]
    _sync(device)
    t0 = time.perf_counter()
    for b, c in zip(plain_dicts, anneal):
        reference_step(ref, opt, b, c, t.grad_clip or 1e9)
    _sync(device)
    reference = (time.perf_counter() - t0) / n

    # the project's model in a plain loop: the same init, batches, loss, optimiser and clipping
    torch.manual_seed(cfg.seed)
    model = build_model_for(cfg, dm).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=t.lr, weight_decay=t.weight_decay)
    model.train()
    _sync(device)
    t0 = time.perf_counter()
    for b, c in zip(on_device, anneal):
        loss, _ = model.loss(b, c)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if t.grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), t.grad_clip)
        opt.step()
    _sync(device)
    plain = (time.perf_counter() - t0) / n

    lightning = _lightning(cfg, dm, epochs, device) / steps
    bare = _lightning(cfg, dm, epochs, device, checkpoint=False) / steps
    return [
        {"device": device, "loop": "reference (plain torch)", "ms/step": 1e3 * reference},
        {"device": device, "loop": "project plain loop", "ms/step": 1e3 * plain},
        {"device": device, "loop": "Lightning (train())", "ms/step": 1e3 * lightning},
        {"device": device, "loop": NO_CHECKPOINT, "ms/step": 1e3 * bare},
    ]


def _lightning(cfg, dm, epochs: int, device: str, checkpoint: bool = True) -> float:
    """Seconds per epoch of the project's model under train()'s Lightning Trainer.

    ``checkpoint=False`` leaves out train()'s checkpoint of every epoch (a diagnosis: what the
    checkpoint costs of Lightning's overhead; train() always writes it).
    """
    import dataclasses

    import torch

    from vaedmp.train.api import build_model_for, build_module, build_trainer
    from vaedmp.train.callbacks import lightning_output

    accel = "gpu" if device == "cuda" else "cpu"
    cfg = dataclasses.replace(cfg, trainer=dataclasses.replace(cfg.trainer, accelerator=accel))
    torch.manual_seed(cfg.seed)
    model = build_model_for(cfg, dm)
    module = build_module(cfg, model, dm)
    module.demos_val = None
    with tempfile.TemporaryDirectory() as tmp:
        trainer, _ = build_trainer(
            cfg,
            logger=False,
            checkpoint_dir=Path(tmp) if checkpoint else None,
            progress=False,
            epoch_line=False,
        )
        t0 = time.perf_counter()
        with lightning_output(progress=False):
            trainer.fit(module, train_dataloaders=dm.train_dataloader())
        _sync(device)
        return (time.perf_counter() - t0) / epochs


if __name__ == "__main__":
    sys.exit(main())
