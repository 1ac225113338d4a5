"""docker/compose.yaml and the Dockerfile, checked without a Docker engine: the services, ports
bound to 127.0.0.1 by default, passwords only from the env file, and every command the stack
runs exists in the platform with the options it passes."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
DOCKER = REPO / "docker"
BIN = Path(sys.executable).parent
VAR = re.compile(r"\$\{(\w+)(?::?[-?]([^}]*))?\}")


def env_example() -> dict[str, str]:
    out = {}
    for line in (DOCKER / ".env.example").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            k, _, v = line.partition("=")
            out[k.strip()] = v.strip()
    return out


def interpolate(text: str, env: dict[str, str]) -> str:
    """Compose's ${VAR}, ${VAR:-default} and ${VAR:?error}, with $$ as a literal $."""

    def sub(m):
        name, default = m.group(1), m.group(2)
        if name in env:
            return env[name]
        if "?" in m.group(0).split(name, 1)[1][:2]:
            raise KeyError(name)
        return default or ""

    return VAR.sub(sub, text.replace("$$", "\0")).replace("\0", "$")


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load((DOCKER / "compose.yaml").read_text())


def test_services_and_dependencies(compose):
    services = compose["services"]
    assert {"postgres", "mlflow", "worker", "dashboard", "rerun"} <= set(services)
    assert "replicas" in services["worker"]["deploy"]  # N sweep workers
    assert services["mlflow"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    cmd = " ".join(services["mlflow"]["command"])
    assert "--backend-store-uri postgresql+psycopg2://" in cmd and "/mlflow" in cmd
    assert "--artifacts-destination /mlartifacts" in cmd
    assert any(v.startswith("mlartifacts:") for v in services["mlflow"]["volumes"])
    assert "mlartifacts" in compose["volumes"]
    init = [v for v in services["postgres"]["volumes"] if "docker-entrypoint-initdb.d" in v]
    assert init and (DOCKER / init[0].split(":")[0].removeprefix("./")).is_file()
    # Optuna's tables are created once, before the proxy (and so the workers) and the dashboard
    for name in ("optuna-proxy", "dashboard"):
        dep = services[name]["depends_on"]["optuna-schema"]
        assert dep["condition"] == "service_completed_successfully", name
    assert "restart" not in services["optuna-schema"]  # a one-shot service


def test_workers_reach_the_study_through_the_storage_proxy(compose):
    services = compose["services"]
    proxy = [str(c) for c in services["optuna-proxy"]["command"]]
    assert proxy[:3] == ["vaedmp", "sweep", "proxy"]
    assert proxy[proxy.index("--storage") + 1].startswith("postgresql+psycopg2://")
    assert proxy[proxy.index("--storage") + 1].endswith("@postgres:5432/optuna")
    port = proxy[proxy.index("--port") + 1]
    worker = [str(c) for c in services["worker"]["command"]]
    assert worker[worker.index("--storage") + 1] == f"grpc://optuna-proxy:{port}"
    assert not [c for c in worker if c.startswith("postgresql")]  # no database URL in a worker
    dep = services["worker"]["depends_on"]
    assert dep["optuna-proxy"]["condition"] == "service_healthy"
    assert "optuna-schema" in services["optuna-proxy"]["depends_on"]
    assert port in " ".join(services["optuna-proxy"]["healthcheck"]["test"])
    assert any(p.endswith(f":{port}") for p in services["optuna-proxy"]["ports"])
    # uvicorn's health check must not kill a busy MLflow server process (5 s by default)
    mlflow = [str(c) for c in services["mlflow"]["command"]]
    assert "--timeout-worker-healthcheck" in mlflow[mlflow.index("--uvicorn-opts") + 1]


def test_mlflow_answers_only_its_own_host_names(compose):
    cmd = [str(c) for c in compose["services"]["mlflow"]["command"]]
    hosts = cmd[cmd.index("--allowed-hosts") + 1].split(",")
    assert "*" not in "".join(hosts)  # DNS-rebinding protection stays on
    assert {h.split(":")[0] for h in hosts} == {"mlflow", "localhost", "127.0.0.1"}
    assert "mlflow:5000" in hosts  # the URL the workers use (http://mlflow:5000)


def test_ports_bound_to_localhost_by_default(compose):
    env = env_example()
    raw = (DOCKER / "compose.yaml").read_text()
    resolved = yaml.safe_load(interpolate(raw, {"POSTGRES_PASSWORD": "x"}))
    n_ports = 0
    for name, svc in resolved["services"].items():
        for port in svc.get("ports", []):
            n_ports += 1
            assert str(port).startswith("127.0.0.1:"), (name, port)
    assert n_ports >= 4
    assert env["BIND_ADDRESS"] == "127.0.0.1"


def test_passwords_come_from_the_env_file(compose):
    raw = (DOCKER / "compose.yaml").read_text()
    env = env_example()
    assert "POSTGRES_PASSWORD" in env
    # no password in compose.yaml at all: the URLs name only the user, libpq reads PGPASSWORD
    code = "\n".join(line.split("#", 1)[0] for line in raw.splitlines())
    assert "PASSWORD" not in code
    resolved = interpolate(code, {**env, "POSTGRES_PASSWORD": "sentinel-pw"})
    assert "sentinel-pw" not in resolved
    urls = re.findall(r"postgresql\S*://\S+", resolved)
    assert len(urls) == 4 and not [u for u in urls if re.match(r"\S+://[^@/]+:[^@/]*@", u)]
    assert env["POSTGRES_PASSWORD"] not in code
    for name, svc in compose["services"].items():
        assert svc.get("env_file", compose["x-platform"]["env_file"]) == ".env"
        assert "POSTGRES_PASSWORD" not in (svc.get("environment") or {})
        if name != "rerun":  # every service that reaches PostgreSQL runs behind the guard
            entry = svc.get("entrypoint") or compose["x-platform"]["entrypoint"]
            assert any(e.endswith("entrypoint.sh") for e in entry), name
    mounts = [v.split(":")[:2] for v in compose["services"]["postgres"]["volumes"]]
    assert ["./entrypoint.sh", compose["services"]["postgres"]["entrypoint"][1]] in mounts
    ignored = (REPO / ".gitignore").read_text() + (DOCKER / ".gitignore").read_text()
    assert ".env" in ignored


def run_entrypoint(password: str | None) -> subprocess.CompletedProcess:
    """docker/entrypoint.sh running a command that prints the PGPASSWORD it received."""
    env = {"PATH": "/usr/bin:/bin"}
    if password is not None:
        env["POSTGRES_PASSWORD"] = password
    return subprocess.run(
        ["sh", str(DOCKER / "entrypoint.sh"), "sh", "-c", 'printf %s "$PGPASSWORD"'],
        env=env,
        capture_output=True,
        text=True,
        timeout=30,
    )


@pytest.mark.parametrize("password", [None, "", env_example()["POSTGRES_PASSWORD"]])
def test_entrypoint_refuses_a_missing_or_placeholder_password(password):
    proc = run_entrypoint(password)
    assert proc.returncode == 64 and proc.stdout == ""  # the command never ran
    (line,) = proc.stderr.splitlines()
    assert "POSTGRES_PASSWORD" in line and "docker/.env" in line
    if password:
        assert f"placeholder '{password}'" in line


def test_entrypoint_passes_the_password_in_the_environment():
    proc = run_entrypoint("s3cret-of-mine")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "s3cret-of-mine"  # as PGPASSWORD, which libpq reads


def _commands(compose):
    resolved = yaml.safe_load(interpolate((DOCKER / "compose.yaml").read_text(), env_example()))
    for name, svc in resolved["services"].items():
        if "command" in svc and svc.get("image", "").startswith("vaedmp"):
            yield name, [str(c) for c in svc["command"]]


@pytest.mark.slow  # runs every service command's --help (about 15 s)
def test_every_command_exists_in_the_platform(compose, tmp_path):
    seen = set()
    for name, cmd in _commands(compose):
        exe = BIN / cmd[0]
        assert exe.is_file(), f"{name}: {cmd[0]} is not installed in the platform"
        seen.add(cmd[0])
        if cmd[0] == "vaedmp":
            from vaedmp.cli import build_parser
            from vaedmp.cli import sweep as sweep_cli
            from vaedmp.sweep.storage import parse_storage

            args = build_parser().parse_args(cmd[1:])
            form, ns = sweep_cli.parse(args)
            assert parse_storage(ns.storage).kind in ("grpc", "postgresql")
            if form == "proxy":
                assert ns.host == "0.0.0.0" and ns.port == 13000 and ns.grace >= 1
                continue
            assert form == "run" and ns.workers == 1
            assert (REPO / ns.file.removeprefix("/app/")).is_file()  # the image copies sweeps/
            continue
        if cmd[0] == "python":  # optuna-schema: its code creates the tables of a storage
            url = f"sqlite:///{tmp_path / 'schema.db'}"
            subprocess.run([str(exe), *cmd[1:-1], url], check=True, timeout=120)
            assert (
                "version_info"
                in subprocess.run(
                    [
                        str(exe),
                        "-c",
                        "import sqlite3,sys; print(sqlite3.connect(sys.argv[1][10:])"
                        ".execute('select name from sqlite_master').fetchall())",
                        url,
                    ],
                    capture_output=True,
                    text=True,
                    check=True,
                    timeout=60,
                ).stdout
            )
            continue
        sub = [cmd[1]] if cmd[0] == "mlflow" else []
        help_text = subprocess.run(
            [str(exe), *sub, "--help"], capture_output=True, text=True, timeout=120
        ).stdout
        values = {cmd[i + 1] for i, c in enumerate(cmd[:-1]) if c == "--uvicorn-opts"}
        for opt in (c for c in cmd if c.startswith("--") and c not in values):
            assert opt in help_text, f"{name}: {cmd[0]} has no option {opt}"
        for value in values:  # options handed on to uvicorn
            uvicorn = subprocess.run(
                [str(BIN / "uvicorn"), "--help"], capture_output=True, text=True, timeout=60
            ).stdout
            for opt in (v for v in value.split() if v.startswith("--")):
                assert opt in uvicorn, f"{name}: uvicorn has no option {opt}"
    assert {"vaedmp", "mlflow", "optuna-dashboard", "rerun", "python"} <= seen


def test_dockerfile_installs_the_platform():
    text = (DOCKER / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.\d+", text, re.M)
    assert "download.pytorch.org/whl/cpu" in text  # the CPU wheel, not the CUDA build
    # the platform with its PostgreSQL extra: the stack's workers and MLflow server need psycopg2
    assert re.search(r'pip install "\.\[postgres\]"$', text, re.M)
    for src in re.findall(r"^COPY (\S+)", text, re.M):
        assert (REPO / src).exists(), src
    assert "USER " in text  # not root
    # the entrypoint of compose.yaml is in the image, and the mount points of the platform's
    # named volumes are created owned by the user the services run as (so they are writable)
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    assert compose["x-platform"]["entrypoint"] == ["/app/docker/entrypoint.sh"]
    assert re.search(r"^COPY docker/entrypoint\.sh \./docker/entrypoint\.sh$", text, re.M)
    user = re.findall(r"^USER (\S+)", text, re.M)[-1]
    chown = re.search(rf"chown {user} ([^\n]+)", text)
    mounts = {
        v.split(":")[1]
        for svc in compose["services"].values()
        if svc.get("image", "").startswith("vaedmp")
        for v in svc.get("volumes", compose["x-platform"]["volumes"])
        if v.split(":")[0] in compose["volumes"]
    }
    assert mounts == {"/data", "/mlartifacts"}
    assert chown and mounts <= set(chown.group(1).split()), chown
