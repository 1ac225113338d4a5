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
    # no literal password: every use is an interpolation that fails when the env file lacks it
    code = "\n".join(line.split("#", 1)[0] for line in raw.splitlines())
    assert not re.search(r"PASSWORD\s*[:=]\s*[^\s$?]", code)  # no PASSWORD: literal
    assert not re.search(r"://[^:/@\s]+:[^$@\s][^@\s]*@", code)  # no user:literal@host
    assert "${POSTGRES_PASSWORD" in code
    assert env["POSTGRES_PASSWORD"] not in raw
    with pytest.raises(KeyError):
        interpolate(raw, {})  # ${POSTGRES_PASSWORD:?...} demands it
    for svc in compose["services"].values():
        assert svc.get("env_file", compose["x-platform"]["env_file"]) == ".env"
        assert "POSTGRES_PASSWORD" not in (svc.get("environment") or {})
    ignored = (REPO / ".gitignore").read_text() + (DOCKER / ".gitignore").read_text()
    assert ".env" in ignored


def _commands(compose):
    resolved = yaml.safe_load(interpolate((DOCKER / "compose.yaml").read_text(), env_example()))
    for name, svc in resolved["services"].items():
        if "command" in svc and svc.get("image", "").startswith("vaedmp"):
            yield name, [str(c) for c in svc["command"]]


def test_every_command_exists_in_the_platform(compose):
    seen = set()
    for name, cmd in _commands(compose):
        exe = BIN / cmd[0]
        assert exe.is_file(), f"{name}: {cmd[0]} is not installed in the platform"
        seen.add(cmd[0])
        if cmd[0] == "vaedmp":
            from vaedmp.cli import build_parser
            from vaedmp.cli import sweep as sweep_cli

            args = build_parser().parse_args(cmd[1:])
            form, ns = sweep_cli.parse(args)
            assert form == "run" and ns.workers == 1
            assert (REPO / ns.file.removeprefix("/app/")).is_file()  # the image copies sweeps/
            continue
        sub = [cmd[1]] if cmd[0] == "mlflow" else []
        help_text = subprocess.run(
            [str(exe), *sub, "--help"], capture_output=True, text=True, timeout=120
        ).stdout
        for opt in (c for c in cmd if c.startswith("--")):
            assert opt in help_text, f"{name}: {cmd[0]} has no option {opt}"
    assert {"vaedmp", "mlflow", "optuna-dashboard", "rerun"} <= seen


def test_dockerfile_installs_the_platform():
    text = (DOCKER / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.\d+", text, re.M)
    assert "download.pytorch.org/whl/cpu" in text  # the CPU wheel, not the CUDA build
    assert re.search(r"pip install \.$", text, re.M)
    for src in re.findall(r"^COPY (\S+)", text, re.M):
        assert (REPO / src).exists(), src
    assert "USER " in text  # not root
