"""The two evaluation paths on whole demonstrations, in radians, per movement type.

* ``recon``: :meth:`MovementModel.reconstruct` -- the transition with the noise inferred from
  x_{t+1} (the paper's training path, its Fig. 4 "reconstruction error").
* ``gen``: :meth:`MovementModel.generate` -- eps = 0, the whole movement rolled out from the
  encoded start, goal and forcing weights: what a robot would execute.

Errors are mean squared errors over steps and joints in original units (radians for joint
angles), averaged over demonstrations. Pure functions: (model, demos) -> numbers.

Shapes: N demonstrations, T steps, D joints.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

import numpy as np

from vaedmp.data.demos import Demonstrations
from vaedmp.models.base import MovementModel, predict

PATHS = ("recon", "gen")


def metric_key(name: str) -> str:
    """A class name made safe for an MLflow metric key."""
    return re.sub(r"[^A-Za-z0-9_.\- ]+", "_", name)


def predictions(model: MovementModel, demos: Demonstrations) -> dict[str, np.ndarray]:
    """The two evaluation paths of ``model`` on ``demos`` in original units.

    Returns:
        {"recon": (N, T, D), "gen": (N, T, D)}; "gen" only for models with dynamics.
    """
    pred = predict(model, demos)
    out = {"recon": pred.recon}
    if pred.gen is not None:
        out["gen"] = pred.gen
    return out


def errors_per_demo(
    model: MovementModel, demos: Demonstrations, steps: slice | None = None
) -> dict[str, np.ndarray]:
    """{"recon": (N,), "gen": (N,)} MSE of every demonstration over steps and joints.

    ``steps`` limits the mean to those steps of the whole-demonstration prediction (a split by
    time: :meth:`~vaedmp.data.datamodule.MotionDataModule.eval_steps`); None: every step.
    """
    pred = predictions(model, demos)
    window = slice(None) if steps is None else steps
    return {
        k: ((v[:, window] - demos.values[:, window]) ** 2).mean(axis=(1, 2))
        for k, v in pred.items()
    }


def metrics_from_errors(
    errors: Mapping[str, np.ndarray], labels: Sequence[str], prefix: str = "val"
) -> dict[str, float]:
    """Per-demonstration errors -> overall and per-class metrics.

    Returns:
        ``{"<prefix>/<path>_mse": .., "<prefix>/<path>_mse/<class>": ..}`` and
        ``<prefix>/<path>_sd``, the standard deviation over demonstrations.
    """
    labels_arr = np.asarray(labels)
    out: dict[str, float] = {}
    for path, err in errors.items():
        out[f"{prefix}/{path}_mse"] = float(np.mean(err))
        out[f"{prefix}/{path}_sd"] = float(np.std(err))
        for c in sorted(set(labels)):
            out[f"{prefix}/{path}_mse/{metric_key(c)}"] = float(np.mean(err[labels_arr == c]))
    return out


def evaluate(
    model: MovementModel,
    demos: Demonstrations,
    prefix: str = "val",
    steps: slice | None = None,
) -> dict[str, float]:
    """Reconstruction and generation MSE in original units, overall and per movement type.

    ``steps``: the steps that count (see :func:`errors_per_demo`). Returns keys ``<prefix>/recon_mse``, ``<prefix>/gen_mse`` (no ``gen`` for the plain VAE),
    ``.../<class>`` per movement type and ``<prefix>/<path>_sd``.
    """
    return metrics_from_errors(errors_per_demo(model, demos, steps), demos.labels, prefix)


def results_table(
    results: Mapping[str, Mapping[str, float]],
    classes: Sequence[str] | None = None,
    prefix: str = "val",
    paths: Sequence[str] = PATHS,
    unit: str = "rad^2",
) -> str:
    """A text table: one row per method x path, one column per movement type plus "all".

    Args:
        results: {method: metrics dict as :func:`evaluate` returns}.
        classes: the movement types (columns); None: those found in the metrics.
        prefix: the metric prefix (``val``, ``train``, ``test``).
        paths: the evaluation paths (rows), in order; missing ones are skipped.
        unit: the unit named in the title line.
    """
    if classes is None:
        found: set[str] = set()
        for m in results.values():
            for k in m:
                head, _, cls = k.partition("_mse/")
                if cls and head.startswith(f"{prefix}/"):
                    found.add(cls)
        classes = sorted(found)
    cols = [metric_key(c) for c in classes]
    width = max([10] + [len(c) + 2 for c in cols])
    mwidth = max([8] + [len(m) + 2 for m in results])
    head = f"{'method':<{mwidth}}{'path':<8}{'all':>{width}}" + "".join(
        f"{c:>{width}}" for c in cols
    )
    lines = [f"MSE ({unit}) on {prefix} demonstrations", head, "-" * len(head)]
    for method, m in results.items():
        for path in paths:
            key = f"{prefix}/{path}_mse"
            if key not in m:
                continue
            row = f"{method:<{mwidth}}{path:<8}{m[key]:>{width}.5f}"
            for c in cols:
                v = m.get(f"{key}/{c}")
                row += f"{'-':>{width}}" if v is None else f"{v:>{width}.5f}"
            lines.append(row)
    return "\n".join(lines)
