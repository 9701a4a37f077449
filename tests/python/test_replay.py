"""The MuJoCo replay suite's regression slice: a PPO rollout of Hopper recorded for real,
perturbed offline, streamed through the real server. Default GDRC (bins on the lattice)
must correct GCM noise about as well as DRC told the discretization, and must not make
continuous noise worse than passing it through."""

import pytest

from reward_critic_experiments import replay, rollouts
from reward_critic_experiments.spec import Perturbation

STEPS = 12000  # three rounds of 4000


@pytest.fixture(scope="module")
def hopper(tmp_path_factory):
    cache = tmp_path_factory.mktemp("rollouts")
    mp = pytest.MonkeyPatch()
    mp.setenv("REWARD_CRITIC_ROLLOUTS", str(cache))
    ro = rollouts.load_or_record("Hopper-v5", 0, STEPS)
    yield ro
    mp.undo()


def test_rollout_is_recorded_cached_and_reloaded(hopper):
    assert len(hopper) == STEPS and hopper.obs.shape == (STEPS, 11) and hopper.actions.shape == (STEPS, 3)
    assert hopper.dones.any(), "episodes end inside the rollout"
    again = rollouts.load(rollouts.path_for("Hopper-v5", 0, STEPS))
    assert (again.rewards == hopper.rewards).all() and again.env_id == "Hopper-v5"


def test_gdrc_finds_the_lattice_and_passes_continuous_noise_through(server, hopper, tmp_path):
    out = tmp_path / "replay.jsonl"
    gcm = Perturbation("gcm", omega=0.3, n_bins=10)
    gaussian = Perturbation("gaussian", omega=0.4)
    todo = replay.settings(["Hopper-v5"], [0], STEPS, [gcm, gaussian])
    import reward_critic as rc

    with rc.Client(server.address) as client:
        assert replay.run(client, todo, ["none", "drc", "gdrc"], out, log=lambda m: None) == 5  # no drc on Gaussian
        assert replay.run(client, todo, ["none", "drc", "gdrc"], out, log=lambda m: None) == 0, "resumed: nothing to redo"
    t = replay.table(replay.load(out))
    g = t[("Hopper-v5", 0, "gcm", 10, 0.3)]
    assert g["gdrc"]["recovered"] >= g["drc"]["recovered"] - 0.05, g
    assert g["gdrc"]["recovered"] >= g["none"]["recovered"] + 0.1, g
    n = t[("Hopper-v5", 0, "gaussian", None, 0.4)]
    assert n["gdrc"]["mae"] <= 1.02 * n["none"]["mae"], n
    by_method = {(r["perturbation"]["kind"], r["method"]): r for r in replay.load(out)}
    last = by_method[("gcm", "gdrc")]["stats"][-1]
    assert last["regime"] == "lattice" and abs(last["lattice_spacing"] - 0.6) < 0.006, last
    assert by_method[("gaussian", "gdrc")]["stats"][-1]["regime"] == "no_lattice"
    md = replay.markdown(replay.load(out))
    assert "within 5 points of drc (of 1): none 0, drc 1, gdrc 1" in md, md
    assert [p.name for p in replay.plot(replay.load(out), tmp_path)] == ["replay-Hopper-v5.png"]
