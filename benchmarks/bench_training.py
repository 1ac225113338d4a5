"""Training speed: epochs of the paper's humanoid set-up (configs/humanoid_5d.yaml: VAE-DMP
5D, 200 hidden, K = 50, l_sub = 10, batch 64), over the same batches:

1. the independent reference: a from-scratch plain-torch VAE-DMP (``reference_vae_dmp.py``, no
   project imports; a test checks that its loss equals the project model's), its own loop;
2. the project's model in a minimal plain-torch loop (same optimiser and clipping);
3. the project's model under the Lightning Trainer exactly as ``train()`` configures it
   (annealing, NaN guard, its checkpoints at ``trainer.checkpoint_every_s``; no MLflow);
4. diagnoses, no target: the same Trainer without checkpoints, and writing one at the end of
   every epoch (``trainer.checkpoint_every_s = 0``, what train() did before the default of 10 s);
   the plain loop with torch's default AdamW instead of the fused one train() uses; and the
   Lightning row split in two: its loop from the first batch's start to the last batch's end
   (ms a step) and the fit's fixed start and end around it (setup, the last checkpoint,
   teardown; ms once a fit), which a fit of these 10 epochs counts against 240 steps. The
   callback that notes those two moments runs in the Lightning row (two hook calls a step).

The optimiser of 1 to 3 is torch's AdamW with its fused kernel where torch has one (the CPU,
CUDA), as ``train()`` uses it, so that the reference ratio compares the models' steps.

The loops run in ``--rounds`` rounds, alternated, and each table figure is the median of its
rounds: one pass of each moved by several per cent between runs on a quiet machine. A ratio is
taken round by round (a loop against the one run just before it in the same round) and the
verdicts use the median of those ratios, which a drift of the machine's speed from round to
round (the host's other load) does not move; the ratio of the medians is printed beside it.

Targets: project plain loop <= 1.2x the reference; Lightning <= 1.1x the project's plain loop.
With CUDA present, the same three are timed on the GPU too.

    .venv/bin/python benchmarks/bench_training.py [--epochs 10] [--rounds 5] [--config ...]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import print_table, verdict, write_results
from reference_vae_dmp import ReferenceVAEDMP
from reference_vae_dmp import train_step as reference_step

ROOT = Path(__file__).resolve().parents[1]


#: the diagnostic rows: Lightning as train() runs it, without checkpoints, and writing one at
#: the end of every epoch (``trainer.checkpoint_every_s = 0``, what train() did before)
NO_CHECKPOINT = "Lightning, no checkpoints"
EVERY_EPOCH = "Lightning, a checkpoint every epoch"
#: the diagnostic row of the optimiser: the plain loop with torch's default (unfused) AdamW
DEFAULT_ADAMW = "plain loop, torch's default AdamW"
#: the diagnostic split of the Lightning row: its loop alone (first batch to last), per step
LOOP_ONLY = "Lightning (train()), its loop alone"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "humanoid_5d.yaml"))
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=5, help="rounds of the loops, alternated")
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
    paired: dict[str, dict[str, list[float]]] = {}
    for device in devices:
        device_rows, paired[device] = _measure(
            cfg, dm, batches, steps, args.epochs, device, args.rounds
        )
        rows += device_rows
    print_table(
        rows,
        f"training epoch, {Path(args.config).stem}, {args.epochs} epochs, "
        f"{torch.get_num_threads()} threads, medians of {args.rounds} alternated rounds",
    )
    for device in devices:
        t = {r["loop"]: r["ms/step"] for r in rows if r["device"] == device}
        paired_ratio = {}
        for name, (num, den) in {
            "plain loop / reference": ("project plain loop", "reference (plain torch)"),
            "Lightning / plain loop": ("Lightning (train())", "project plain loop"),
            "no checkpoints / plain loop": (NO_CHECKPOINT, "project plain loop"),
            "every epoch / plain loop": (EVERY_EPOCH, "project plain loop"),
            "Lightning's loop alone / plain loop": (LOOP_ONLY, "project plain loop"),
            "default AdamW / plain loop": (DEFAULT_ADAMW, "project plain loop"),
        }.items():
            per_round = _ratios(paired[device], num, den)
            paired_ratio[name] = statistics.median(per_round)  # what the verdicts use
            print(
                f"{device} {name}: {t[num] / t[den]:.3f}x (ratio of the medians), "
                f"{paired_ratio[name]:.3f}x (median of the rounds: "
                + " / ".join(f"{r:.3f}" for r in per_round)
                + ")"
            )
        ref, pl = paired_ratio["plain loop / reference"], paired_ratio["Lightning / plain loop"]
        verdict(f"training_vs_reference_{device}", f"{ref:.2f}x", "<= 1.2x", ref <= 1.2)
        verdict(f"training_lightning_{device}", f"{pl:.2f}x", "<= 1.1x", pl <= 1.1)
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


def _ratios(times: dict[str, list[float]], num: str, den: str) -> list[float]:
    """Round by round, the time of loop ``num`` over that of loop ``den`` of the same round."""
    return [a / b for a, b in zip(times[num], times[den])]


def _measure(
    cfg, dm, batches, steps: int, epochs: int, device: str, rounds: int
) -> tuple[list[dict], dict[str, list[float]]]:
    """ms/step of the loops on ``device`` in ``rounds`` alternated rounds: the table rows (the
    medians) and every round's figure of each loop."""
    split: dict[str, list[float]] = {"loop": [], "fixed": []}  # the Lightning row's, per round

    def lightning_split() -> float:
        per_epoch, loop_s, fixed_s = _lightning(cfg, dm, epochs, device, split=True)
        split["loop"].append(loop_s / (epochs * steps))
        split["fixed"].append(fixed_s)
        return per_epoch / steps

    loops = {
        "reference (plain torch)": lambda: _reference(cfg, dm, batches, steps, device),
        "project plain loop": lambda: _plain(cfg, dm, batches, steps, device),
        DEFAULT_ADAMW: lambda: _plain(cfg, dm, batches, steps, device, fused=False),
        "Lightning (train())": lightning_split,
        NO_CHECKPOINT: lambda: _lightning(cfg, dm, epochs, device, checkpoint=False) / steps,
        EVERY_EPOCH: lambda: _lightning(cfg, dm, epochs, device, every_s=0.0) / steps,
    }
    times: dict[str, list[float]] = {name: [] for name in loops}
    for _ in range(rounds):
        for name, loop in loops.items():
            times[name].append(1e3 * loop())
    times[LOOP_ONLY] = [1e3 * t for t in split["loop"]]
    rows = [
        {
            "device": device,
            "loop": name,
            "ms/step": statistics.median(ts),
            "rounds": " / ".join(f"{t:.3g}" for t in ts),
        }
        for name, ts in times.items()
    ]
    rows.append(
        {
            "device": device,
            "loop": "Lightning (train()), the fit's start and end (ms once a fit)",
            "ms/step": 1e3 * statistics.median(split["fixed"]),
            "rounds": " / ".join(f"{1e3 * t:.3g}" for t in split["fixed"]),
        }
    )
    return rows, times


def _per_step(step, batches, cfg, steps: int, device: str) -> float:
    """Seconds per call of ``step(batch, c)`` over ``batches``, c the annealing weight of eq. 21
    at each batch's epoch (``steps`` batches an epoch), as train()'s callback sets it."""
    from vaedmp.train.callbacks import anneal_c

    anneal = [anneal_c(i // steps, cfg.trainer.anneal_epochs) for i in range(len(batches))]
    _sync(device)
    t0 = time.perf_counter()
    for b, c in zip(batches, anneal):
        step(b, c)
    _sync(device)
    return (time.perf_counter() - t0) / len(batches)


def _reference(cfg, dm, batches, steps: int, device: str) -> float:
    """Seconds per step of the independent reference over ``batches``."""
    import torch

    from vaedmp.train.api import build_model_for

    t = cfg.trainer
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
    fused = True if device in ("cpu", "cuda") else None  # torch's fused kernel, as train()'s
    opt = torch.optim.AdamW(ref.parameters(), lr=t.lr, weight_decay=t.weight_decay, fused=fused)
    plain_dicts = [b.to(device).__dict__ for b in batches]
    clip = t.grad_clip or 1e9
    return _per_step(
        lambda b, c: reference_step(ref, opt, b, c, clip), plain_dicts, cfg, steps, device
    )


def _plain(cfg, dm, batches, steps: int, device: str, fused: bool = True) -> float:
    """Seconds per step of the project's model in a plain loop: the same init, batches, loss,
    optimiser (train()'s ``adamw``; ``fused=False``: torch's default AdamW) and clipping as the
    reference."""
    import torch

    from vaedmp.train.api import build_model_for
    from vaedmp.train.stacked_optim import adamw

    t = cfg.trainer
    torch.manual_seed(cfg.seed)
    model = build_model_for(cfg, dm).to(device)
    make = adamw if fused else torch.optim.AdamW
    opt = make(model.parameters(), lr=t.lr, weight_decay=t.weight_decay)
    model.train()

    def step(b, c):
        loss, _ = model.loss(b, c)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if t.grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), t.grad_clip)
        opt.step()

    return _per_step(step, [b.to(device) for b in batches], cfg, steps, device)


def _lightning(
    cfg,
    dm,
    epochs: int,
    device: str,
    checkpoint: bool = True,
    every_s: float | None = None,
    split: bool = False,
):
    """Seconds per epoch of the project's model under train()'s Lightning Trainer.

    ``checkpoint=False`` leaves out train()'s checkpoints (a diagnosis: what they cost of
    Lightning's overhead; train() always writes them); ``every_s`` replaces the config's
    ``trainer.checkpoint_every_s``. ``split=True`` returns (seconds per epoch, seconds from
    the first batch's start to the last batch's end, the rest of the fit in seconds).
    """
    import dataclasses

    import torch

    from vaedmp.train.api import build_model_for, build_module, build_trainer
    from vaedmp.train.callbacks import lightning_output

    accel = "gpu" if device == "cuda" else "cpu"
    trainer_cfg = dataclasses.replace(cfg.trainer, accelerator=accel)
    if every_s is not None:
        trainer_cfg = dataclasses.replace(trainer_cfg, checkpoint_every_s=every_s)
    cfg = dataclasses.replace(cfg, trainer=trainer_cfg)
    torch.manual_seed(cfg.seed)
    model = build_model_for(cfg, dm)
    module = build_module(cfg, model, dm)
    module.demos_val = None
    marks = _batch_marks(device) if split else None
    with tempfile.TemporaryDirectory() as tmp:
        trainer, _ = build_trainer(
            cfg,
            logger=False,
            checkpoint_dir=Path(tmp) if checkpoint else None,
            progress=False,
            epoch_line=False,
            callbacks=[marks] if marks is not None else (),
        )
        t0 = time.perf_counter()
        with lightning_output(progress=False):
            trainer.fit(module, train_dataloaders=dm.train_dataloader())
        _sync(device)
        total = time.perf_counter() - t0
    if marks is None:
        return total / epochs
    loop = marks.last_end - marks.first_start
    return total / epochs, loop, total - loop


def _batch_marks(device: str):
    """A Lightning callback noting when the first training batch starts and the last one ends
    (``first_start``, ``last_end``: ``time.perf_counter`` seconds)."""
    from lightning.pytorch import Callback

    class BatchMarks(Callback):
        first_start: float | None = None
        last_end: float | None = None

        def on_train_batch_start(self, *args) -> None:
            if self.first_start is None:
                _sync(device)
                self.first_start = time.perf_counter()

        def on_train_batch_end(self, *args) -> None:
            _sync(device)
            self.last_end = time.perf_counter()

    return BatchMarks()


if __name__ == "__main__":
    sys.exit(main())
