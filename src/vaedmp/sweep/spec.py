"""A sweep file (``sweeps/*.yaml``): base config, search space, objective, sampler, pruner, budget.

Example (``sweeps/humanoid.yaml`` is a complete one, with its base config inline)::

    study: humanoid-vaedmp           # Optuna study name = MLflow parent run name
    base: ../configs/humanoid_5d.yaml  # training config, relative to this file (or a mapping)
    overrides: [trainer.max_epochs=40]
    experiment: sweep-humanoid       # MLflow experiment of the parent and child runs
    space:                           # dotted config key -> distribution
      data.l_sub: {type: int, low: 10, high: 40, step: 5}
      model.latent_dim: {type: int, low: 2, high: 8}
      model.alpha: {type: float, low: 5.0, high: 50.0, log: true}
      model.hidden: {type: categorical, choices: [100, 200]}
    objective:
      metric: val/gen_rmse           # val/gen_mse, val/recon_mse (rad^2) or their *_rmse (rad)
      direction: minimize
      train_time: false              # true: 2nd objective, training seconds (no pruning then)
    sampler: {name: tpe, seed: 0}    # tpe | cmaes | gp | grid | random  (+ any sampler kwargs)
    pruner: {name: median, n_startup_trials: 4, n_warmup_steps: 5}  # median | successive_halving | none
    n_trials: 20                     # total budget of the study (finished trials); grid:
                                     # at most the grid's points, by default all of them
    timeout: 1140                    # seconds per worker (null: none)
    workers: 2
    ensemble: 1                      # K > 1: each worker trains K trials at a time as one
                                     # batched model where their shapes agree
    storage: sqlite:///optuna.db
    heartbeat: {interval: 10, grace: 30, max_retry: 1}

No code names in YAML: samplers and pruners are picked by a visible ``match`` here. The file is
read by :mod:`vaedmp.train.yaml_io` (unquoted ``1e-3`` is a float, quoted ``"1e3"`` a string) and
validated like the run config: every field against its declared type
(:func:`vaedmp.train.config.check_fields`), then the rules between fields.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Collection
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

from vaedmp.errors import ConfigError, DataError, VaedmpError
from vaedmp.train import yaml_io
from vaedmp.train.config import check_fields, require, require_at_least

if TYPE_CHECKING:  # pragma: no cover
    import optuna

SamplerName = Literal["tpe", "cmaes", "gp", "grid", "random"]
PrunerName = Literal["median", "successive_halving", "none"]
ParamType = Literal["int", "float", "categorical"]
Direction = Literal["minimize", "maximize"]
SAMPLERS: tuple[str, ...] = get_args(SamplerName)
PRUNERS: tuple[str, ...] = get_args(PrunerName)
PARAM_TYPES: tuple[str, ...] = get_args(ParamType)
TOP_KEYS = (
    "study",
    "base",
    "overrides",
    "experiment",
    "space",
    "objective",
    "sampler",
    "pruner",
    "n_trials",
    "timeout",
    "workers",
    "ensemble",
    "storage",
    "tracking_uri",
    "heartbeat",
)


@dataclass
class Param:
    """One dimension of the search space: a dotted config key and its distribution."""

    name: str  # "data.l_sub"
    type: ParamType
    low: float | None = None
    high: float | None = None
    step: float | None = None
    log: bool = False
    choices: list[Any] | None = None

    def __post_init__(self) -> None:
        key = f"space.{self.name}"
        check_fields(self, f"{key}.")
        require("." in self.name, key, self.name, "a dotted config key such as data.l_sub")
        if self.type == "categorical":
            require(bool(self.choices), f"{key}.choices", self.choices, "a non-empty list")
            return
        for bound in ("low", "high"):
            v = getattr(self, bound)
            require(v is not None, f"{key}.{bound}", v, "a number")
            if self.type == "int":
                require(float(v).is_integer(), f"{key}.{bound}", v, "an integer")
        require(self.low <= self.high, f"{key}.high", self.high, f"a number >= low ({self.low})")
        if self.log:
            require(self.low > 0, f"{key}.low", self.low, "a positive number (log scale)")
        if self.step is not None:
            ok = self.step > 0 and not self.log
            require(ok, f"{key}.step", self.step, "a positive number, not with log")
            if self.type == "int":  # suggest_int takes int(step): 0.5 would be 0, 1.5 would be 1
                ok = float(self.step).is_integer()
                require(ok, f"{key}.step", self.step, "an integer (the parameter is an int)")

    def written(self) -> dict[str, Any]:
        """The distribution as a sweep file writes it (no name; unset keys left out)."""
        d = asdict(self)
        return {k: v for k, v in d.items() if k != "name" and v is not None and v is not False}

    def suggest(self, trial: optuna.Trial) -> Any:
        """Ask ``trial`` for a value of this parameter."""
        if self.type == "categorical":
            return trial.suggest_categorical(self.name, self.choices)  # type: ignore[arg-type]
        if self.type == "int":
            return trial.suggest_int(
                self.name, int(self.low), int(self.high), step=int(self.step or 1), log=self.log
            )
        return trial.suggest_float(self.name, self.low, self.high, step=self.step, log=self.log)

    def distribution(self) -> optuna.distributions.BaseDistribution:
        """The Optuna distribution that :meth:`suggest` asks for."""
        from optuna.distributions import (
            CategoricalDistribution,
            FloatDistribution,
            IntDistribution,
        )

        if self.type == "categorical":
            return CategoricalDistribution(self.choices)  # type: ignore[arg-type]
        if self.type == "int":
            return IntDistribution(
                int(self.low), int(self.high), step=int(self.step or 1), log=self.log
            )
        return FloatDistribution(self.low, self.high, step=self.step, log=self.log)  # type: ignore[arg-type]

    def ends(self) -> list[Any]:
        """The values at the ends of the range (as Optuna samples it, on the step), or the choices."""
        if self.type == "categorical":
            return list(self.choices or [])
        dist = self.distribution()
        return [dist.low, dist.high]  # type: ignore[attr-defined]

    def grid(self) -> list[Any]:
        """All values, for the grid sampler (needs ``choices``, an int range or a float step)."""
        if self.type == "categorical":
            return list(self.choices or [])
        if self.type == "int" and not self.log:
            return list(range(int(self.low), int(self.high) + 1, int(self.step or 1)))
        if self.type == "float" and self.step is not None:
            n = int(math.floor((self.high - self.low) / self.step + 1e-9))  # type: ignore[operator]
            return [round(self.low + i * self.step, 12) for i in range(n + 1)]  # type: ignore[operator]
        raise ConfigError(
            f"space.{self.name}", asdict(self), "choices, an int range or a float step (grid)"
        )


@dataclass
class Objective:
    """What a trial returns: a validation metric, optionally with the training time."""

    metric: str = "val/gen_rmse"
    direction: Direction = "minimize"
    train_time: bool = False

    def __post_init__(self) -> None:
        check_fields(self, "objective.")
        ok = self.metric.startswith(("val/", "train/"))
        require(ok, "objective.metric", self.metric, "a metric name like val/gen_rmse")

    @property
    def monitor(self) -> str:
        """The per-epoch metric the pruner watches (the MSE behind an RMSE objective)."""
        return (
            self.metric[: -len("_rmse")] + "_mse" if self.metric.endswith("_rmse") else self.metric
        )

    @property
    def directions(self) -> list[str]:
        """The study's directions: the metric's, then ``minimize`` for the training time."""
        return [self.direction, "minimize"] if self.train_time else [self.direction]

    @property
    def names(self) -> list[str]:
        """The objective names, in the order of :attr:`directions`."""
        return [self.metric, "train_time_s"] if self.train_time else [self.metric]

    def value(self, metrics: dict[str, float]) -> float:
        """The objective from the final metrics of a run (``*_rmse`` = sqrt of ``*_mse``)."""
        if self.metric in metrics:
            return float(metrics[self.metric])
        if self.monitor != self.metric and self.monitor in metrics:
            return math.sqrt(max(float(metrics[self.monitor]), 0.0))
        raise ConfigError(
            "objective.metric",
            self.metric,
            f"one of the run's metrics: {', '.join(sorted(metrics))}",
        )


@dataclass
class SweepSpec:
    """A validated sweep file. ``base`` is the training config as a nested dict."""

    study: str
    base: dict[str, Any]
    space: list[Param]
    overrides: list[str] = field(default_factory=list)
    experiment: str | None = None
    objective: Objective = field(default_factory=Objective)
    sampler: dict[str, Any] = field(default_factory=lambda: {"name": "tpe"})
    pruner: dict[str, Any] = field(default_factory=lambda: {"name": "median"})
    n_trials: int = 20
    timeout: float | None = None
    workers: int = 1
    ensemble: int = 1
    storage: str | None = None
    tracking_uri: str | None = None
    heartbeat: dict[str, int] = field(
        default_factory=lambda: {"interval": 10, "grace": 30, "max_retry": 1}
    )
    source: str | None = None  # the file it came from

    def __post_init__(self) -> None:
        check_fields(self)
        require(bool(self.study.strip()), "study", self.study, "a study name")
        require(bool(self.space), "space", self.space, "at least one parameter")
        names = [p.name for p in self.space]
        require(len(set(names)) == len(names), "space", names, "distinct parameter names")
        sampler, pruner = self.sampler.get("name"), self.pruner.get("name")
        require(sampler in SAMPLERS, "sampler.name", sampler, " | ".join(SAMPLERS))
        require(pruner in PRUNERS, "pruner.name", pruner, " | ".join(PRUNERS))
        if self.objective.train_time:
            require(
                pruner == "none",
                "pruner.name",
                pruner,
                "none with objective.train_time (Optuna cannot prune multi-objective studies)",
            )
            require(
                sampler not in ("cmaes", "gp"),
                "sampler.name",
                sampler,
                "tpe, grid or random for a multi-objective study",
            )
        require_at_least(self, n_trials=1, workers=1, ensemble=1)
        if self.ensemble > 1:
            require(
                not self.objective.train_time,
                "ensemble",
                self.ensemble,
                "1 with objective.train_time (the trials of one batched model share their "
                "training seconds)",
            )
        if sampler == "grid":  # each point once: past the grid Optuna repeats points
            size = self.grid_size()
            require(
                self.n_trials <= size,  # type: ignore[operator]
                "n_trials",
                self.n_trials,
                f"at most {size}, the points of the grid (the grid sampler runs each once)",
            )
        require(
            self.timeout is None or self.timeout > 0, "timeout", self.timeout, "null or seconds > 0"
        )
        self.heartbeat = _heartbeat(self.heartbeat)
        ok = all(isinstance(o, str) for o in self.overrides)
        require(ok, "overrides", self.overrides, "a list of section.key=value strings")

    @property
    def experiment_name(self) -> str:
        """The MLflow experiment: ``experiment``, else ``sweep-<study>``."""
        return self.experiment or f"sweep-{self.study}"

    # -- Optuna objects ------------------------------------------------------------------
    def make_sampler(self) -> optuna.samplers.BaseSampler:
        """The sampler named in the file, its other keys passed as keyword arguments."""
        import optuna

        def build(name: str, kwargs: dict[str, Any]) -> optuna.samplers.BaseSampler:
            match name:
                case "tpe":
                    return optuna.samplers.TPESampler(**kwargs)
                case "cmaes":
                    return optuna.samplers.CmaEsSampler(**kwargs)
                case "gp":
                    return optuna.samplers.GPSampler(**kwargs)
                case "random":
                    return optuna.samplers.RandomSampler(**kwargs)
                case "grid":
                    space = {p.name: p.grid() for p in self.space}
                    return optuna.samplers.GridSampler(space, **kwargs)
            raise AssertionError(name)  # validated in __post_init__

        return _build("sampler", self.sampler, build)

    def make_pruner(self) -> optuna.pruners.BasePruner:
        """The pruner named in the file (``none``: never prune)."""
        import optuna

        def build(name: str, kwargs: dict[str, Any]) -> optuna.pruners.BasePruner:
            match name:
                case "median":
                    return optuna.pruners.MedianPruner(**kwargs)
                case "successive_halving":
                    return optuna.pruners.SuccessiveHalvingPruner(**kwargs)
                case "none":
                    return optuna.pruners.NopPruner()
            raise AssertionError(name)  # validated in __post_init__

        return _build("pruner", self.pruner, build)

    def grid_size(self) -> int | None:
        """The number of grid points (None unless the sampler is ``grid``)."""
        if self.sampler["name"] != "grid":
            return None
        return math.prod(len(p.grid()) for p in self.space)

    def to_dict(self) -> dict[str, Any]:
        """The spec as a plain dict (what ``from_dict`` reads; the base config inline)."""
        d = asdict(self)
        d["space"] = {p.name: p.written() for p in self.space}
        return d

    def with_options(self, **changes: Any) -> SweepSpec:
        """A copy with some top-level fields replaced (None values are ignored)."""
        d = self.to_dict()
        d.update({k: v for k, v in changes.items() if v is not None})
        return from_dict(d, source=self.source)


def _build(key: str, settings: dict[str, Any], build: Callable[[str, dict[str, Any]], Any]) -> Any:
    """``build(name, other keys)``; a TypeError (a bad keyword) names the ``key`` section."""
    kwargs = {k: v for k, v in settings.items() if k != "name"}
    try:
        return build(settings["name"], kwargs)
    except TypeError as exc:
        raise ConfigError(key, settings, f"valid {key} arguments ({exc})") from exc


def _heartbeat(given: dict[str, Any]) -> dict[str, int]:
    """The heartbeat settings: the defaults updated with ``given``, validated."""
    hb = {"interval": 10, "grace": 30, "max_retry": 1}
    unknown = sorted(set(given) - set(hb))
    if unknown:
        raise ConfigError(f"heartbeat.{unknown[0]}", None, "interval, grace, max_retry")
    hb.update(given)
    for k, v in hb.items():
        ok = not isinstance(v, bool) and isinstance(v, int) and v >= (0 if k == "max_retry" else 1)
        require(ok, f"heartbeat.{k}", v, "a positive integer")
    require(
        hb["grace"] > hb["interval"],
        "heartbeat.grace",
        hb["grace"],
        f"> heartbeat.interval ({hb['interval']})",
    )
    return hb


def from_dict(
    raw: dict[str, Any], *, source: str | None = None, root: Path | None = None
) -> SweepSpec:
    """A SweepSpec from a nested dict. ``base`` may be a path (relative to ``root``) or a dict."""
    require(isinstance(raw, dict), "sweep", raw, "a mapping")
    raw = copy.deepcopy(raw)
    unknown = sorted(set(raw) - set(TOP_KEYS) - {"source"})
    if unknown:
        raise ConfigError(unknown[0], raw[unknown[0]], f"one of {', '.join(TOP_KEYS)}")
    raw.pop("source", None)
    for key in ("study", "base", "space"):
        require(key in raw, key, None, "a value (required key of a sweep file)")
    base = _base_config(raw.pop("base"), root)
    space = _space(raw.pop("space"))
    objective = raw.pop("objective", None) or {}
    if isinstance(objective, str):
        objective = {"metric": objective}
    require(isinstance(objective, dict), "objective", objective, "a metric name or a mapping")
    bad = sorted(set(objective) - {"metric", "direction", "train_time"})
    if bad:
        raise ConfigError(f"objective.{bad[0]}", objective[bad[0]], "metric, direction, train_time")
    for key in ("sampler", "pruner"):
        v = raw.get(key)
        if isinstance(v, str):
            raw[key] = {"name": v}
        elif v is None and key in raw:
            raw[key] = {"name": "none"} if key == "pruner" else {"name": "tpe"}
        else:
            require(v is None or isinstance(v, dict), key, v, "a name or a mapping with a name")
    if (raw.get("sampler") or {}).get("name") == "grid" and "n_trials" not in raw:
        raw["n_trials"] = math.prod(len(p.grid()) for p in space)  # the whole grid
    return SweepSpec(base=base, space=space, objective=Objective(**objective), source=source, **raw)


def _base_config(base: Any, root: Path | None) -> dict[str, Any]:
    """The base training config: a mapping, or read from a path relative to ``root``."""
    if isinstance(base, (str, Path)):
        path = Path(base)
        if not path.is_absolute() and root is not None:
            path = root / path
        base, _ = yaml_io.read_yaml(path, "config file")
        base.setdefault("name", path.stem)
    require(isinstance(base, dict), "base", base, "a config file path or a mapping")
    return base


def _space(space_raw: Any) -> list[Param]:
    """The search space: one :class:`Param` per dotted config key."""
    require(
        isinstance(space_raw, dict),
        "space",
        space_raw,
        "a mapping of dotted config keys to distributions",
    )
    space = []
    for name, dist in space_raw.items():
        require(
            isinstance(dist, dict),
            f"space.{name}",
            dist,
            "a mapping with type, low/high or choices",
        )
        bad = sorted(set(dist) - {"type", "low", "high", "step", "log", "choices"})
        if bad:
            raise ConfigError(
                f"space.{name}.{bad[0]}", dist[bad[0]], "type, low, high, step, log, choices"
            )
        dist = {"type": "categorical" if "choices" in dist else "float", **dist}
        space.append(Param(name=str(name), **dist))
    return space


def load_spec(path: str | Path, check: Callable[[SweepSpec], None] | None = None) -> SweepSpec:
    """Read and validate a sweep file.

    Args:
        path: the sweep file.
        check: a further check of the validated spec (``vaedmp sweep`` passes
            :func:`vaedmp.sweep.objective.check_trial_configs`); its ConfigError is reported at
            the key's line like the file's own.

    Raises:
        DataError: an unreadable file or invalid YAML (with the line), or a bad key or value
            (the dotted key, what was expected and the key's line).
    """
    path = Path(path)
    raw, text = yaml_io.read_yaml(path, "sweep file")
    try:
        spec = from_dict(raw, source=str(path), root=path.parent)
        if check is not None:
            check(spec)
        return spec
    except ConfigError as exc:
        raise DataError(str(exc), path, yaml_io.line_of(text, exc.key)) from exc


def located(exc: ConfigError, path: str | Path, given: Collection[str] = ()) -> VaedmpError:
    """``exc`` as a DataError at the line of its key in the sweep file ``path``.

    For errors found once the study's storage is open (a search space that the study's earlier
    trials refuse, a sampler argument): the file and line where the key is written. A key the
    file does not write, or one in ``given`` (set on the command line, e.g. ``storage`` by
    ``--storage``), gives ``exc`` itself.
    """
    try:
        text = Path(path).read_text()
    except OSError:
        return exc
    line = None if exc.key.split(".")[0] in given else yaml_io.line_of(text, exc.key)
    return exc if line is None else DataError(str(exc), path, line)
