"""MLflow: tracking URI, experiments, runs, params and artifacts (imported lazily by train()).

The default tracking URI is ``MLFLOW_TRACKING_URI`` or ``sqlite:///<cwd>/mlflow.db`` -- never
MLflow's ``file:`` store, which MLflow 3 refuses.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from vaedmp.errors import VaedmpError

TAG_FAILURE = "vaedmp.failure"
TAG_CHECKPOINT_DIR = "vaedmp.checkpoint_dir"
TAG_DATA_NAME = "vaedmp.data.name"
TAG_DATA_HASH = "vaedmp.data.hash"
TAG_FAMILY = "vaedmp.model.family"
PARENT_TAG = "mlflow.parentRunId"
TAG_GIT_COMMIT = "mlflow.source.git.commit"
TAG_USER = "mlflow.user"
TAG_SOURCE_NAME = "mlflow.source.name"
TAG_SOURCE_TYPE = "mlflow.source.type"


def resolve_uri(uri: str | None = None) -> str:
    """The tracking URI: ``uri``, else MLFLOW_TRACKING_URI, else sqlite:///<cwd>/mlflow.db.

    Raises:
        ConfigError: a plain path (``mlflow.db``, ``/tmp/runs``): MLflow would read it as its
            ``file:`` store, which MLflow 3 refuses; the error shows the ``sqlite:///`` URI.
            An empty ``uri`` (``--tracking-uri ''``, an unset shell variable), which would
            otherwise fall back to the default store unsaid.
    """
    if uri is not None and not str(uri).strip():
        from vaedmp.errors import ConfigError

        raise ConfigError(
            "--tracking-uri",
            uri,
            "a tracking URI such as sqlite:///mlflow.db (leave it out for "
            "MLFLOW_TRACKING_URI or ./mlflow.db)",
        )
    if uri:
        return _checked_uri(uri, "--tracking-uri")
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return _checked_uri(env, "MLFLOW_TRACKING_URI")
    return f"sqlite:///{Path.cwd() / 'mlflow.db'}"


def _checked_uri(uri: str, key: str) -> str:
    import re

    if re.match(r"^[A-Za-z][A-Za-z0-9+.-]*:", uri) or uri in ("databricks",):
        return uri  # a scheme: sqlite:, http(s)://, postgresql://, file:, databricks://...
    from vaedmp.errors import ConfigError

    example = f"sqlite:///{Path(uri).expanduser().absolute()}"
    raise ConfigError(
        key, uri, f"a tracking URI such as {example} or http://HOST:PORT, not a plain path"
    )


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI (query string dropped); None for other stores."""
    if not uri.startswith("sqlite:///"):
        return None
    path = uri[len("sqlite:///") :].split("?", 1)[0]
    return Path(path) if path and path != ":memory:" else None


@contextlib.contextmanager
def store_lock(db: Path) -> Iterator[None]:
    """An exclusive ``fcntl.flock`` on ``<db>.lock`` (beside the database) while the block runs.

    The lock file is created when missing and never removed (removing it would let two processes
    lock two different files). Where it cannot be created (a read-only folder: nobody can create
    or migrate the database there either) the block runs unlocked.
    """
    import fcntl

    try:
        db.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(f"{db}.lock", os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def client(uri: str, *, create: bool = True):
    """An ``MlflowClient`` on the tracking URI ``uri``, its store created and migrated.

    With ``create=False`` (commands that only read runs) a SQLite store that does not exist is
    a VaedmpError naming it, rather than a new empty database in its place.

    MLflow creates (and migrates) a new SQLite store's tables on first use without any lock
    between processes: two processes on a new file crash (``duplicate column name: step``,
    ``table _alembic_tmp_tags already exists``). The first use of a SQLite store in a process
    therefore runs under :func:`store_lock`; later processes wait there, then find the schema
    complete. MLflow caches the store per process: later calls hold the lock only for an instant.
    """
    from mlflow.tracking import MlflowClient

    db = sqlite_path(uri)
    if db is None:
        return MlflowClient(tracking_uri=uri)
    if not create and not db.is_file():
        raise VaedmpError(
            f"no MLflow tracking store at {db} ({uri}); give the one the run was trained in "
            "with --tracking-uri or MLFLOW_TRACKING_URI"
        )
    with store_lock(db):
        cl = MlflowClient(tracking_uri=uri)  # its TracingClient creates the store (and tables)
        cl.search_experiments(max_results=1)  # the store, should a later MLflow defer it
    return cl


def artifact_location(uri: str, name: str) -> str | None:
    """Where a new experiment's artifacts go.

    Beside a SQLite store (``<db dir>/mlruns/<name>``), not in whatever the working directory
    happens to be; None (the server decides) for other stores.
    """
    if not uri.startswith("sqlite:///"):
        return None
    db = Path(uri[len("sqlite:///") :])
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
    return (db.parent.resolve() / "mlruns" / safe).as_uri()


def experiment_id(cl, name: str) -> str:
    """The id of the experiment ``name``, created when missing (tolerates a concurrent create)."""
    exp = cl.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    try:
        return cl.create_experiment(
            name, artifact_location=artifact_location(cl.tracking_uri, name)
        )
    except Exception:  # another process created it first (re-raised otherwise)
        exp = cl.get_experiment_by_name(name)
        if exp is None:
            raise
        return exp.experiment_id


def get_run(cl, run_id: str):
    """The MLflow run ``run_id``; unknown ids raise VaedmpError naming them."""
    try:
        return cl.get_run(run_id)
    except Exception as exc:  # MlflowException for unknown or malformed ids, re-raised
        raise VaedmpError(
            f"no MLflow run {run_id!r} in the tracking store {cl.tracking_uri} ({exc})"
        ) from exc


def log_params(cl, run_id: str, params: dict[str, str]) -> None:
    """Log params in batches (MLflow limits a batch to 100 params, values to 6000 chars)."""
    from mlflow.entities import Param

    items = [Param(k[:250], str(v)[:6000]) for k, v in params.items()]
    for i in range(0, len(items), 100):
        cl.log_batch(run_id, params=items[i : i + 100])


def metric_items(metrics: dict[str, float], step: int) -> list:
    """The finite metrics at ``step`` as MLflow ``Metric`` s, stamped now (one timestamp)."""
    import math
    import time

    from mlflow.entities import Metric

    ts = int(time.time() * 1000)
    return [Metric(k, float(v), ts, int(step)) for k, v in metrics.items() if math.isfinite(v)]


def log_items(cl, run_id: str, items: list) -> None:
    """Log ``Metric`` s (of :func:`metric_items`, any steps) in batches of 500."""
    for i in range(0, len(items), 500):
        cl.log_batch(run_id, metrics=items[i : i + 500])


def log_metrics(cl, run_id: str, metrics: dict[str, float], step: int) -> None:
    """Log the finite metrics at ``step`` in batches of 500 (one timestamp for all)."""
    log_items(cl, run_id, metric_items(metrics, step))


def log_text(cl, run_id: str, text: str, name: str) -> None:
    """Log ``text`` as the artifact file ``name``."""
    cl.log_text(run_id, text, name)


def log_file(cl, run_id: str, path: str | Path, artifact_dir: str | None = None) -> None:
    """Log the file ``path`` as an artifact (under ``artifact_dir``)."""
    cl.log_artifact(run_id, str(path), artifact_dir)


def download(run_id: str, artifact: str, uri: str, dst: str | Path | None = None) -> Path:
    """Download one artifact of a run to ``dst`` (a temporary dir by default)."""
    import mlflow.artifacts

    dst = Path(dst or tempfile.mkdtemp(prefix="vaedmp-"))
    client(uri)  # the store first, under the lock of a new SQLite file
    try:
        return Path(
            mlflow.artifacts.download_artifacts(
                run_id=run_id, artifact_path=artifact, dst_path=str(dst), tracking_uri=uri
            )
        )
    except Exception as exc:  # a missing artifact, re-raised as VaedmpError
        raise VaedmpError(f"MLflow run {run_id!r} has no artifact {artifact!r} ({exc})") from exc


def terminate(cl, run_id: str, status: str, reason: str | None = None) -> None:
    """End a run as FINISHED, FAILED or KILLED, with the reason as the ``vaedmp.failure`` tag."""
    if reason:
        cl.set_tag(run_id, TAG_FAILURE, reason[:5000])
    cl.set_terminated(run_id, status)


def failure_status(exc: BaseException) -> str:
    """KILLED for a pruned trial or an interrupt, FAILED otherwise (optuna is not imported)."""
    names = {cls.__name__ for cls in type(exc).__mro__}
    if "TrialPruned" in names or isinstance(exc, (KeyboardInterrupt, SystemExit)):
        return "KILLED"
    return "FAILED"


def git_commit(cwd: str | Path | None = None) -> str | None:
    """``git rev-parse HEAD`` of the checkout holding ``cwd`` (default: the current folder).

    None outside a git checkout, without a ``git`` program, or when git takes over 5 s.
    """
    import subprocess

    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and len(commit) >= 40 else None


def user() -> str:
    """The user name (``getpass.getuser()``; ``"unknown"`` where the system has none)."""
    import getpass

    try:
        return getpass.getuser()
    except (OSError, KeyError, ImportError):
        return "unknown"


def provenance_tags() -> dict[str, str]:
    """MLflow's own provenance tags of a new run: user, source and git commit (in a checkout).

    ``MlflowClient.create_run`` sets none of them (only the fluent ``mlflow.start_run`` does).
    """
    import sys

    tags = {
        TAG_USER: user(),
        TAG_SOURCE_TYPE: "LOCAL",
        TAG_SOURCE_NAME: Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python",
    }
    commit = git_commit()
    if commit is not None:
        tags[TAG_GIT_COMMIT] = commit
    return tags


def log_dataset(
    cl, run_id: str, values: Any, name: str, digest: str, source: str, context: str = "train"
) -> None:
    """Log a data set as the run's MLflow dataset input (``mlflow.data.from_numpy``).

    Args:
        cl: the MLflow client.
        run_id: the run.
        values: the (N, T, D) array: its schema and profile (shape) are recorded.
        name: the data set's name.
        digest: its content hash.
        source: a file or folder (recorded as a local source) or a built-in source's name
            (recorded as a code source with the tag ``vaedmp.data.source``).
        context: the ``mlflow.data.context`` input tag.
    """
    import warnings

    import mlflow.data
    from mlflow.data.code_dataset_source import CodeDatasetSource
    from mlflow.entities import DatasetInput, InputTag

    path = Path(source).expanduser()
    src: Any = (
        str(path.resolve())
        if path.exists()
        else CodeDatasetSource(tags={"vaedmp.data.source": source})
    )
    with warnings.catch_warnings():  # MLflow registers its local source class twice
        warnings.filterwarnings("ignore", message="The specified dataset source can be")
        ds = mlflow.data.from_numpy(values, source=src, name=name, digest=digest)
    tag = InputTag(key="mlflow.data.context", value=context)
    cl.log_inputs(run_id, datasets=[DatasetInput(ds._to_mlflow_entity(), tags=[tag])])


def default_run_name(cfg: Any) -> str:
    """A run name made of the config's name and key settings.

    ``<name>-<family>[-d<latent_dim>]-lsub<l_sub>-s<seed>``, e.g.
    ``humanoid_5d-vae_dmp-d5-lsub10-s0`` (latent_dim with the family's default where unset).
    """
    from vaedmp.train.config import resolved_dict

    try:
        model = resolved_dict(cfg)["model"]
    except VaedmpError:  # a bad model config: the run still gets a name, and fails later
        model = cfg.model
    dim = model.get("latent_dim")
    parts = [cfg.name, cfg.family, *([f"d{dim}"] if dim is not None else [])]
    return "-".join([*parts, f"lsub{cfg.data.l_sub}", f"s{cfg.seed}"])


def run_tags(run: Any) -> dict[str, str]:
    """The tags of an MLflow ``Run`` as a plain dict."""
    return dict(run.data.tags)
