"""A sweep file (``sweeps/*.yaml``): base config, search space, objective, sampler, pruner, budget.

Example (``sweeps/humanoid.yaml``)::

    study: humanoid-vaedmp           # Optuna study name = MLflow parent run name
    base: ../configs/humanoid.yaml   # training config, relative to this file (or an inline mapping)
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
    n_trials: 20                     # total budget of the study (finished trials)
    timeout: 1140                    # seconds per worker (null: none)
    workers: 2
    storage: sqlite:///optuna.db
    heartbeat: {interval: 10, grace: 30, max_retry: 1}

No code names in YAML: samplers and pruners are picked by a visible ``match`` here.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from vaedmp.errors import ConfigError, DataError

if TYPE_CHECKING:  # pragma: no cover
    import optuna

SAMPLERS = ("tpe", "cmaes", "gp", "grid", "random")
PRUNERS = ("median", "successive_halving", "none")
PARAM_TYPES = ("int", "float", "categorical")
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
    "storage",
    "tracking_uri",
    "heartbeat",
)


@dataclass
class Param:
    """One dimension of the search space: a dotted config key and its distribution."""

    name: str  # "data.l_sub"
    type: str  # int | float | categorical
    low: float | None = None
    high: float | None = None
    step: float | None = None
    log: bool = False
    choices: list[Any] | None = None

    def __post_init__(self) -> None:
        key = f"space.{self.name}"
        if "." not in self.name:
            raise ConfigError(key, self.name, "a dotted config key such as data.l_sub")
        if self.type not in PARAM_TYPES:
            raise ConfigError(f"{key}.type", self.type, " | ".join(PARAM_TYPES))
        if self.type == "categorical":
            if not isinstance(self.choices, list) or not self.choices:
                raise ConfigError(f"{key}.choices", self.choices, "a non-empty list")
            return
        for bound in ("low", "high"):
            v = getattr(self, bound)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"{key}.{bound}", v, "a number")
            if self.type == "int" and not float(v).is_integer():
                raise ConfigError(f"{key}.{bound}", v, "an integer")
        if self.low > self.high:  # type: ignore[operator]
            raise ConfigError(f"{key}.high", self.high, f"a number >= low ({self.low})")
        if self.log and self.low <= 0:  # type: ignore[operator]
            raise ConfigError(f"{key}.low", self.low, "a positive number (log scale)")
        if self.step is not None:
            if isinstance(self.step, bool) or not isinstance(self.step, (int, float)):
                raise ConfigError(f"{key}.step", self.step, "a positive number")
            if self.step <= 0 or self.log:
                raise ConfigError(f"{key}.step", self.step, "a positive number, not with log")

    def suggest(self, trial: optuna.Trial) -> Any:
        """Ask ``trial`` for a value of this parameter."""
        if self.type == "categorical":
            return trial.suggest_categorical(self.name, self.choices)  # type: ignore[arg-type]
        if self.type == "int":
            return trial.suggest_int(
                self.name, int(self.low), int(self.high), step=int(self.step or 1), log=self.log
            )
        return trial.suggest_float(self.name, self.low, self.high, step=self.step, log=self.log)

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
    direction: str = "minimize"
    train_time: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.metric, str) or not self.metric.startswith(("val/", "train/")):
            raise ConfigError("objective.metric", self.metric, "a metric name like val/gen_rmse")
        if self.direction not in ("minimize", "maximize"):
            raise ConfigError("objective.direction", self.direction, "minimize or maximize")
        if not isinstance(self.train_time, bool):
            raise ConfigError("objective.train_time", self.train_time, "true or false")

    @property
    def monitor(self) -> str:
        """The per-epoch metric the pruner watches (the MSE behind an RMSE objective)."""
        return (
            self.metric[: -len("_rmse")] + "_mse" if self.metric.endswith("_rmse") else self.metric
        )

    @property
    def directions(self) -> list[str]:
        return [self.direction, "minimize"] if self.train_time else [self.direction]

    @property
    def names(self) -> list[str]:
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
    storage: str | None = None
    tracking_uri: str | None = None
    heartbeat: dict[str, int] = field(
        default_factory=lambda: {"interval": 10, "grace": 30, "max_retry": 1}
    )
    source: str | None = None  # the file it came from

    def __post_init__(self) -> None:
        if not isinstance(self.study, str) or not self.study.strip():
            raise ConfigError("study", self.study, "a study name")
        if not self.space:
            raise ConfigError("space", self.space, "at least one parameter")
        names = [p.name for p in self.space]
        if len(set(names)) != len(names):
            raise ConfigError("space", names, "distinct parameter names")
        if self.sampler.get("name") not in SAMPLERS:
            raise ConfigError("sampler.name", self.sampler.get("name"), " | ".join(SAMPLERS))
        if self.pruner.get("name") not in PRUNERS:
            raise ConfigError("pruner.name", self.pruner.get("name"), " | ".join(PRUNERS))
        if self.objective.train_time and self.pruner["name"] != "none":
            raise ConfigError(
                "pruner.name",
                self.pruner["name"],
                "none with objective.train_time (Optuna cannot prune multi-objective studies)",
            )
        if self.sampler["name"] in ("cmaes", "gp") and self.objective.train_time:
            raise ConfigError(
                "sampler.name",
                self.sampler["name"],
                "tpe, grid or random for a multi-objective study",
            )
        if self.sampler["name"] == "grid":
            for p in self.space:
                p.grid()
        for key, low in (("n_trials", 1), ("workers", 1)):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ConfigError(key, v, f"an integer >= {low}")
        if self.timeout is not None and (
            isinstance(self.timeout, bool)
            or not isinstance(self.timeout, (int, float))
            or self.timeout <= 0
        ):
            raise ConfigError("timeout", self.timeout, "null or seconds > 0")
        hb = {"interval": 10, "grace": 30, "max_retry": 1}
        unknown = set(self.heartbeat) - set(hb)
        if unknown:
            raise ConfigError(f"heartbeat.{sorted(unknown)[0]}", None, "interval, grace, max_retry")
        hb.update(self.heartbeat)
        for k, v in hb.items():
            if isinstance(v, bool) or not isinstance(v, int) or v < (0 if k == "max_retry" else 1):
                raise ConfigError(f"heartbeat.{k}", v, "a positive integer")
        if hb["grace"] <= hb["interval"]:
            raise ConfigError(
                "heartbeat.grace", hb["grace"], f"> heartbeat.interval ({hb['interval']})"
            )
        self.heartbeat = hb
        if not isinstance(self.overrides, list) or not all(
            isinstance(o, str) for o in self.overrides
        ):
            raise ConfigError("overrides", self.overrides, "a list of section.key=value strings")

    @property
    def experiment_name(self) -> str:
        return self.experiment or f"sweep-{self.study}"

    # -- Optuna objects ------------------------------------------------------------------
    def make_sampler(self) -> optuna.samplers.BaseSampler:
        """The sampler named in the file, its other keys passed as keyword arguments."""
        import optuna

        kwargs = {k: v for k, v in self.sampler.items() if k != "name"}
        try:
            match self.sampler["name"]:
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
        except TypeError as exc:
            raise ConfigError("sampler", self.sampler, f"valid sampler arguments ({exc})") from exc
        raise AssertionError(self.sampler["name"])  # validated in __post_init__

    def make_pruner(self) -> optuna.pruners.BasePruner:
        """The pruner named in the file (``none``: never prune)."""
        import optuna

        kwargs = {k: v for k, v in self.pruner.items() if k != "name"}
        try:
            match self.pruner["name"]:
                case "median":
                    return optuna.pruners.MedianPruner(**kwargs)
                case "successive_halving":
                    return optuna.pruners.SuccessiveHalvingPruner(**kwargs)
                case "none":
                    return optuna.pruners.NopPruner()
        except TypeError as exc:
            raise ConfigError("pruner", self.pruner, f"valid pruner arguments ({exc})") from exc
        raise AssertionError(self.pruner["name"])

    def grid_size(self) -> int | None:
        if self.sampler["name"] != "grid":
            return None
        return math.prod(len(p.grid()) for p in self.space)

    def to_dict(self) -> dict[str, Any]:
        """The spec as a plain dict (what ``from_dict`` reads; the base config inline)."""
        d = asdict(self)
        d["space"] = {
            p["name"]: {
                k: v for k, v in p.items() if k != "name" and v is not None and v is not False
            }
            for p in d["space"]
        }
        return d

    def with_options(self, **changes: Any) -> SweepSpec:
        """A copy with some top-level fields replaced (None values are ignored)."""
        d = self.to_dict()
        d.update({k: v for k, v in changes.items() if v is not None})
        return from_dict(d, source=self.source)


def from_dict(
    raw: dict[str, Any], *, source: str | None = None, root: Path | None = None
) -> SweepSpec:
    """A SweepSpec from a nested dict. ``base`` may be a path (relative to ``root``) or a dict."""
    if not isinstance(raw, dict):
        raise ConfigError("sweep", raw, "a mapping")
    raw = copy.deepcopy(raw)
    unknown = sorted(set(raw) - set(TOP_KEYS) - {"source"})
    if unknown:
        raise ConfigError(unknown[0], raw[unknown[0]], f"one of {', '.join(TOP_KEYS)}")
    raw.pop("source", None)
    for key in ("study", "base", "space"):
        if key not in raw:
            raise ConfigError(key, None, "a value (required key of a sweep file)")
    base = raw.pop("base")
    if isinstance(base, (str, Path)):
        from vaedmp.train.config import _read_yaml

        path = Path(base)
        if not path.is_absolute() and root is not None:
            path = root / path
        base = _read_yaml(path)
        base.setdefault("name", path.stem)
    if not isinstance(base, dict):
        raise ConfigError("base", base, "a config file path or a mapping")
    space_raw = raw.pop("space")
    if not isinstance(space_raw, dict):
        raise ConfigError("space", space_raw, "a mapping of dotted config keys to distributions")
    space = []
    for name, dist in space_raw.items():
        if not isinstance(dist, dict):
            raise ConfigError(f"space.{name}", dist, "a mapping with type, low/high or choices")
        bad = sorted(set(dist) - {"type", "low", "high", "step", "log", "choices"})
        if bad:
            raise ConfigError(
                f"space.{name}.{bad[0]}", dist[bad[0]], "type, low, high, step, log, choices"
            )
        dist = {k: _number(v) for k, v in dist.items()}
        dist.setdefault("type", "categorical" if "choices" in dist else "float")
        space.append(Param(name=str(name), **dist))
    objective = raw.pop("objective", None) or {}
    if isinstance(objective, str):
        objective = {"metric": objective}
    if not isinstance(objective, dict):
        raise ConfigError("objective", objective, "a metric name or a mapping")
    bad = sorted(set(objective) - {"metric", "direction", "train_time"})
    if bad:
        raise ConfigError(f"objective.{bad[0]}", objective[bad[0]], "metric, direction, train_time")
    for key in ("sampler", "pruner"):
        v = raw.get(key)
        if isinstance(v, str):
            raw[key] = {"name": v}
        elif v is None and key in raw:
            raw[key] = {"name": "none"} if key == "pruner" else {"name": "tpe"}
        elif v is not None and not isinstance(v, dict):
            raise ConfigError(key, v, "a name or a mapping with a name")
        if isinstance(raw.get(key), dict):
            raw[key] = {k: _number(x) for k, x in raw[key].items()}
    if "timeout" in raw:
        raw["timeout"] = _number(raw["timeout"])
    return SweepSpec(base=base, space=space, objective=Objective(**objective), source=source, **raw)


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file.

    Raises:
        DataError: an unreadable file or invalid YAML (with the line).
        ConfigError: a bad key or value (the dotted key and what was expected).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise DataError(f"cannot read the sweep file ({exc.strerror})", path) from exc
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise DataError(
            f"invalid YAML: {getattr(exc, 'problem', None) or exc}",
            path,
            None if mark is None else mark.line + 1,
        ) from exc
    if not isinstance(raw, dict):
        raise DataError("a sweep file must be a YAML mapping", path, 1)
    try:
        return from_dict(raw, source=str(path), root=path.parent)
    except ConfigError as exc:
        raise DataError(str(exc), path, _line_of(text, exc.key)) from exc


def _line_of(text: str, dotted: str) -> int | None:
    """The 1-based line of a dotted key (``sampler.name``, ``space.data.l_sub.high``) in a YAML
    file, following the indentation of block mappings; flow mappings give their line."""
    parts = str(dotted).split(".")
    lines = text.splitlines()
    start, indent, found, k = 0, -1, None, 0
    while k < len(parts):
        hit = None
        for i in range(start, len(lines)):
            line = lines[i]
            stripped = line.lstrip()
            if not stripped or stripped.startswith("#"):
                continue
            ind = len(line) - len(stripped)
            if ind <= indent:
                break  # left the block of the previous key
            for j in range(len(parts), k, -1):  # longest dotted name first: "data.l_sub:"
                if stripped.startswith(".".join(parts[k:j]) + ":"):
                    hit = (i, ind, j)
                    break
            if hit:
                break
        if hit is None:
            if found is not None and f"{parts[k]}:" in lines[found - 1]:
                return found  # inside a flow mapping on that line
            return found
        i, indent, k = hit
        start, found = i + 1, i + 1
    return found


def _number(v: Any) -> Any:
    """YAML 1.1 reads ``1e-3`` as a string: make it a float."""
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            return v
    if isinstance(v, list):
        return [_number(x) for x in v]
    return v
