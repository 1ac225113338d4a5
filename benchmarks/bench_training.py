"""Training overhead: epochs of the paper's humanoid set-up (configs/humanoid_5d.yaml: VAE-DMP
5D, 200 hidden, K = 50, l_sub = 10, batch 64) under the Lightning Trainer exactly as ``train()``
configures it (annealing, NaN guard, last.ckpt every epoch; no MLflow) vs a minimal plain-torch
loop over the same model and the same batches. Target: Lightning / plain <= 1.3.

    .venv/bin/python benchmarks/bench_training.py [--epochs 3] [--config configs/humanoid_5d.yaml]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import print_table, write_results

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "humanoid_5d.yaml"))
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)

    import torch

    from vaedmp.train.api import build_datamodule, build_model_for, build_module, build_trainer
    from vaedmp.train.callbacks import lightning_output
    from vaedmp.train.config import load_config

    over = [f"trainer.max_epochs={args.epochs}", "tracking.enabled=false"]
    if args.threads:
        over.append(f"trainer.num_threads={args.threads}")
    cfg = load_config(args.config, over)
    if cfg.trainer.num_threads:
        torch.set_num_threads(cfg.trainer.num_threads)
    dm = build_datamodule(cfg)
    steps = len(dm.train_dataloader())

    # plain torch: the same model init, loader, loss, optimiser and clipping
    torch.manual_seed(cfg.seed)
    model = build_model_for(cfg, dm)
    opt = torch.optim.AdamW(
        model.parameters(), lr=cfg.trainer.lr, weight_decay=cfg.trainer.weight_decay
    )
    loader = dm.train_dataloader()
    model.train()
    t0 = time.perf_counter()
    for epoch in range(args.epochs):
        loader.sampler.set_epoch(epoch)
        c = min(1.0, 0.01 + epoch / max(cfg.trainer.anneal_epochs, 1))
        for batch in loader:
            loss, _ = model.loss(batch, c)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.trainer.grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.trainer.grad_clip)
            opt.step()
    plain = (time.perf_counter() - t0) / args.epochs

    # Lightning, as train() configures it (minus MLflow)
    torch.manual_seed(cfg.seed)
    model = build_model_for(cfg, dm)
    module = build_module(cfg, model, dm)
    module.demos_val = None
    with tempfile.TemporaryDirectory() as tmp:
        trainer, _ = build_trainer(
            cfg, logger=False, checkpoint_dir=Path(tmp), progress=False, epoch_line=False
        )
        t0 = time.perf_counter()
        with lightning_output(progress=False):
            trainer.fit(module, train_dataloaders=dm.train_dataloader())
        lightning = (time.perf_counter() - t0) / args.epochs

    rows = [
        {
            "loop": "plain torch",
            "s/epoch": plain,
            "ms/step": 1e3 * plain / steps,
            "steps/epoch": steps,
        },
        {
            "loop": "Lightning (train())",
            "s/epoch": lightning,
            "ms/step": 1e3 * lightning / steps,
            "steps/epoch": steps,
        },
        {"loop": "ratio", "s/epoch": lightning / plain, "ms/step": "", "steps/epoch": ""},
    ]
    print_table(
        rows,
        f"training epoch, {Path(args.config).stem}, {args.epochs} epochs, "
        f"{torch.get_num_threads()} threads",
    )
    if not args.no_write:
        write_results("training", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
