"""The StatefulSet's pod, run with `podman kube play` (podman 4.3 plays Pods, Deployments and
PersistentVolumeClaims, not StatefulSets): the pod template of deploy/k8s/statefulset.yaml
becomes replica 0's Pod, its volumeClaimTemplate replica 0's claim, as the StatefulSet
controller would make them. Checked: env (auth on, JSON logs), the securityContext (uid
10001, read-only root filesystem, no capabilities), the claim's volume keeping sessions
across a pod replaced with SIGTERM, the token mount read-only at its path.

What no test here exercises, and why (deploy/README.md says the same):
- the gRPC probes: podman 4.3 turns only exec/httpGet/tcpSocket liveness probes into health
  checks and ignores gRPC ones (the pod gets no health check), so the test asks the same
  question from the host with `reward-critic-server --health-check` (the readiness probe's
  service, reward_critic.v1.RewardCritic);
- the Secret volume: podman 4.3's kube play panics (nil pointer in VolumeFromSecret) on a
  secret volume, so the test mounts the same tokens file from a hostPath at the same path;
- the headless Service, resources, replicas and the rollout: no cluster.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

import reward_critic as rc
from conftest import REPO
from podman import podman, wait_serving

POD, CLAIM = "reward-critic-0", "data-reward-critic-0"
ADDRESS = "127.0.0.1:50051"  # kube play publishes the containerPorts on the host


def replica_zero(image: str, tokens_dir: str) -> tuple[dict, dict]:
    """(Pod, PersistentVolumeClaim) of replica 0, from the StatefulSet as written."""
    docs = {d["kind"]: d for d in yaml.safe_load_all((REPO / "deploy" / "k8s" / "statefulset.yaml").read_text())}
    sts = docs["StatefulSet"]
    template = copy.deepcopy(sts["spec"]["template"])
    spec = template["spec"]
    (server,) = spec["containers"]
    server["image"] = image
    claim_template = sts["spec"]["volumeClaimTemplates"][0]
    assert {m["name"] for m in server["volumeMounts"]} == {claim_template["metadata"]["name"], "tokens"}
    spec["volumes"] = [v for v in spec["volumes"] if v["name"] != "tokens"] + [
        {"name": "tokens", "hostPath": {"path": tokens_dir, "type": "Directory"}},
        {"name": claim_template["metadata"]["name"], "persistentVolumeClaim": {"claimName": CLAIM}},
    ]
    pod = {"apiVersion": "v1", "kind": "Pod", "metadata": {"name": POD, "labels": template["metadata"]["labels"]}, "spec": spec}
    claim = {"apiVersion": "v1", "kind": "PersistentVolumeClaim", "metadata": {"name": CLAIM}, "spec": claim_template["spec"]}
    return pod, claim


def clean() -> None:
    podman("pod", "rm", "-f", "-t", "0", POD, check=False)
    podman("volume", "rm", "-f", CLAIM, check=False)


@pytest.fixture
def played(server_image, tmp_path):
    clean()
    tokens_dir = tmp_path / "tokens"
    tokens_dir.mkdir()
    (tokens_dir / "tokens.txt").write_text("# one token per line\nkube-token\n")
    tokens_dir.chmod(0o755)
    (tokens_dir / "tokens.txt").chmod(0o644)
    pod, claim = replica_zero(server_image, str(tokens_dir))
    (tmp_path / "pod.yaml").write_text(yaml.safe_dump(pod))
    (tmp_path / "claim.yaml").write_text(yaml.safe_dump(claim))
    yield tmp_path
    clean()


def test_the_statefulset_pod_runs_with_its_security_context_and_keeps_sessions_on_its_claim(played):
    podman("kube", "play", str(played / "claim.yaml"))
    podman("kube", "play", str(played / "pod.yaml"))
    wait_serving(ADDRESS)
    container = f"{POD}-server"
    cfg = podman("inspect", container, "--format", "{{.Config.User}} {{.HostConfig.ReadonlyRootfs}} {{len .HostConfig.CapAdd}}").stdout.split()
    assert cfg == ["10001:10001", "true", "0"], cfg
    status = podman("exec", container, "cat", "/proc/1/status").stdout
    assert [line.split()[1] for line in status.splitlines() if line.startswith("Uid:")] == ["10001"]
    caps = [line.split()[1] for line in status.splitlines() if line.startswith("CapEff:")]
    assert caps == ["0000000000000000"], caps
    assert podman("exec", container, "sh", "-c", "echo x > /etc/x", check=False).returncode != 0, "read-only root"
    assert podman("exec", container, "sh", "-c", "echo x >> /etc/reward-critic/tokens.txt", check=False).returncode != 0

    rng = np.random.default_rng(0)
    obs, acts = rng.normal(size=(300, 3)).astype(np.float32), rng.normal(size=(300, 1)).astype(np.float32)
    observed = np.where(rng.random(300) < 0.3, 1.5, 0.5).astype(np.float32)
    with rc.Client(ADDRESS) as anonymous, pytest.raises(rc.Unauthenticated):
        anonymous.list_sessions()  # REWARD_CRITIC_AUTH_TOKEN_FILE from the env reached the server
    with rc.Client(ADDRESS, token="kube-token") as client:
        s = client.create_session(obs_dim=3, act_dim=1, method="drc", n_bins=2, reward_range=(0, 2), hidden=(16,))
        s.correct(obs, acts, observed)
        before = s.correct(obs, acts, observed, train=False)
    logs = podman("logs", container)
    assert '"level":"INFO"' in logs.stdout + logs.stderr, "REWARD_CRITIC_LOG_FORMAT=json"

    # Replace the pod as a rollout would: SIGTERM within terminationGracePeriodSeconds, a new pod on the claim.
    podman("pod", "stop", "-t", "45", POD)
    assert podman("inspect", container, "--format", "{{.State.ExitCode}}").stdout.strip() == "0"
    podman("pod", "rm", POD)
    podman("kube", "play", str(played / "pod.yaml"))
    wait_serving(ADDRESS)
    with rc.Client(ADDRESS, token="kube-token") as client:
        after = client.get_session(s.id).correct(obs, acts, observed, train=False)
    assert after.tobytes() == before.tobytes()
