"""The container image and manifests, checked without a Docker engine or a cluster:
paths, ports, users and variables against the real binary, and schema validation with
real validators (Compose spec, Kubernetes 1.37)."""

import re
import subprocess
import sys
import tomllib

import yaml
from dockerfile_parse import DockerfileParser

from conftest import REPO, server_bin

DEPLOY = REPO / "deploy"


def final_stage(path):
    parser = DockerfileParser(path=str(path))
    stages, current = [], []
    for instr in parser.structure:
        if instr["instruction"] == "FROM":
            current = []
            stages.append(current)
        current.append(instr)
    return stages, parser


def server_help():
    return subprocess.run([server_bin(), "--help"], capture_output=True, text=True, check=True).stdout


def test_dockerfile_matches_the_binary():
    stages, parser = final_stage(DEPLOY / "Dockerfile")
    assert len(stages) == 2, "multi-stage: build, then runtime"
    build, runtime = stages
    # Base images are build args (a registry-less host names local ones); their defaults are the official images.
    defaults = dict(a["value"].split("=", 1) for a in parser.structure if a["instruction"] == "ARG" and "=" in a["value"])
    base = lambda stage: re.sub(r"\$\{(\w+)\}", lambda m: defaults[m.group(1)], stage[0]["value"].split()[0])  # noqa: E731
    assert base(build).startswith("rust:1.95") and base(runtime) == "debian:bookworm-slim"
    # Every COPY of the build stage names a path that exists in the repository.
    for instr in build:
        if instr["instruction"] == "COPY":
            for src in instr["value"].split()[:-1]:
                assert (REPO / src).exists(), src
    # The build covers every workspace member (cargo needs them all to resolve).
    members = tomllib.loads((REPO / "Cargo.toml").read_text())["workspace"]["members"]
    copied = {p for i in build if i["instruction"] == "COPY" for p in i["value"].split()[:-1]}
    assert set(members) <= copied, (members, copied)
    bin_name = tomllib.loads((REPO / "server/Cargo.toml").read_text())["bin"][0]["name"]

    by = lambda name: [i["value"] for i in runtime if i["instruction"] == name]  # noqa: E731
    env = parser.envs
    assert by("ENTRYPOINT") == [f'["{bin_name}"]']
    assert any(bin_name in v for v in by("COPY"))
    user = by("USER")[-1]
    assert user not in ("0", "root"), "runs as non-root"
    assert re.search(rf"--uid {user}\b", " ".join(by("RUN"))), "the USER is the created account"
    listen_port = env["REWARD_CRITIC_LISTEN"].rsplit(":", 1)[1]
    metrics_port = env["REWARD_CRITIC_METRICS_LISTEN"].rsplit(":", 1)[1]
    assert "127.0.0.1:50051" in server_help(), "the binary's default port is the image's"
    assert listen_port == "50051"
    assert set(" ".join(by("EXPOSE")).split()) == {listen_port, metrics_port}
    assert by("VOLUME") == [env["REWARD_CRITIC_DATA_DIR"]]
    health = by("HEALTHCHECK")[0]
    assert "--health-check" in health and f"127.0.0.1:{listen_port}" in health
    assert by("STOPSIGNAL") == ["SIGTERM"]
    ignored = (REPO / ".dockerignore").read_text().split()
    assert "target" in ignored and ".venv" in ignored


def test_every_variable_used_in_deploy_is_a_real_flag():
    flags = set(re.findall(r"env: (REWARD_CRITIC_[A-Z_]+)=", server_help()))
    assert "REWARD_CRITIC_LISTEN" in flags and "REWARD_CRITIC_AUTH_TOKEN_FILE" in flags
    used = set()
    for path in [DEPLOY / "Dockerfile", DEPLOY / "compose.yaml", *DEPLOY.glob("k8s/*.yaml")]:
        used |= set(re.findall(r"REWARD_CRITIC_[A-Z_]+", path.read_text()))
    # The example trainer's own variables are not server flags.
    used -= {"REWARD_CRITIC_ADDRESS", "REWARD_CRITIC_TOKEN_FILE"}
    assert used and used <= flags, used - flags


def test_compose_file_follows_the_compose_spec():
    path = DEPLOY / "compose.yaml"
    result = subprocess.run(
        [sys.executable, "-m", "check_jsonschema", "--builtin-schema", "vendor.compose-spec", str(path)], capture_output=True, text=True
    )
    assert result.returncode == 0, result.stdout + result.stderr
    compose = yaml.safe_load(path.read_text())
    for name, svc in compose["services"].items():
        assert (DEPLOY / svc["build"]["context"] / svc["build"]["dockerfile"]).exists(), name
    server = compose["services"]["server"]
    assert server["environment"]["REWARD_CRITIC_AUTH_TOKEN_FILE"] == "/run/secrets/reward_critic_tokens"
    assert "sessions:/data" in server["volumes"]
    assert compose["services"]["trainer"]["depends_on"]["server"]["condition"] == "service_healthy"


def k8s_docs():
    docs = {}
    for path in (DEPLOY / "k8s").glob("*.yaml"):
        if path.name != "kustomization.yaml":
            for d in yaml.safe_load_all(path.read_text()):
                docs[d["kind"]] = d
    return docs


def test_kubernetes_manifests_validate_and_agree():
    files = [str(p) for p in (DEPLOY / "k8s").glob("*.yaml") if p.name != "kustomization.yaml"]
    result = subprocess.run([sys.executable, "-m", "kubernetes_validate", "--strict", *files], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    kustomize = yaml.safe_load((DEPLOY / "k8s/kustomization.yaml").read_text())
    assert sorted(kustomize["resources"]) == sorted(p.split("/")[-1] for p in files)

    docs = k8s_docs()
    sts, svc, secret = docs["StatefulSet"], docs["Service"], docs["Secret"]
    assert sts["spec"]["serviceName"] == svc["metadata"]["name"] and svc["spec"]["clusterIP"] == "None"
    pod = sts["spec"]["template"]["spec"]
    (c,) = pod["containers"]
    env = {e["name"]: e["value"] for e in c["env"]}
    ports = {p["name"]: p["containerPort"] for p in c["ports"]}
    assert env["REWARD_CRITIC_LISTEN"].endswith(f":{ports['grpc']}") and env["REWARD_CRITIC_METRICS_LISTEN"].endswith(f":{ports['metrics']}")
    assert {p["name"]: p["port"] for p in svc["spec"]["ports"]} == ports
    for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
        assert c[probe]["grpc"]["port"] == ports["grpc"], probe
    assert c["readinessProbe"]["grpc"]["service"] == "reward_critic.v1.RewardCritic"
    mounts = {m["name"]: m["mountPath"] for m in c["volumeMounts"]}
    assert mounts["data"] == env["REWARD_CRITIC_DATA_DIR"]
    assert sts["spec"]["volumeClaimTemplates"][0]["metadata"]["name"] == "data"
    assert env["REWARD_CRITIC_AUTH_TOKEN_FILE"].startswith(mounts["tokens"])
    token_file = env["REWARD_CRITIC_AUTH_TOKEN_FILE"].rsplit("/", 1)[1]
    assert token_file in secret["stringData"]
    assert pod["securityContext"]["runAsUser"] == 10001 and pod["securityContext"]["runAsNonRoot"]
    assert pod["terminationGracePeriodSeconds"] > float(env["REWARD_CRITIC_SHUTDOWN_TIMEOUT"])


def test_health_check_mode_fails_without_a_server_and_passes_with_one(server):
    dead = subprocess.run([server_bin(), "--health-check", "--listen", "127.0.0.1:9"], capture_output=True, text=True)
    assert dead.returncode == 1 and "UNREACHABLE" in dead.stdout
    live = subprocess.run([server_bin(), "--health-check", "--listen", server.address], capture_output=True, text=True)
    assert live.returncode == 0 and live.stdout.strip() == "SERVING"
