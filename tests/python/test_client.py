"""The Python client against the real server: every contract call and error class."""

import dataclasses
import json
import socket

import numpy as np
import pytest

import reward_critic as rc
from conftest import Server


def flip_data(rows, rng, omega=0.3):
    """CartPole-like: true reward +1, flipped to -1 with probability omega."""
    obs = rng.uniform(-1, 1, (rows, 4)).astype(np.float32)
    actions = np.eye(2, dtype=np.float32)[rng.integers(0, 2, rows)]
    rewards = np.where(rng.random(rows) < omega, -1.0, 1.0).astype(np.float32)
    return obs, actions, rewards


def test_session_lifecycle_and_recovery(client):
    s = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(32, 32), seed=1)
    assert s.id and s.method == "drc"
    rng = np.random.default_rng(0)
    obs, actions, rewards = flip_data(500, rng)
    before = s.correct(obs, actions, rewards, train=False)
    assert before.dtype == np.float32 and before.shape == (500,)
    assert not s.last.corrected and np.array_equal(before, rewards), "pass-through before the first round"
    for _ in range(3):
        out = s.correct(*flip_data(2000, rng))
        assert s.last.trained and s.last.corrected
    obs, actions, rewards = flip_data(2000, rng)
    out = s.correct(obs, actions, rewards, train=False)
    assert np.mean(out == 1.0) > 0.99 and np.mean(rewards == 1.0) < 0.75

    st = s.stats()
    assert (st.rounds, st.samples_seen, st.chosen_bins) == (3, 6000, 2)
    assert st["rounds"] == 3 and st.reward_range == (-2.0, 2.0) and len(st.cross_entropy) == 1
    again = client.get_session(s.id)
    assert again.id == s.id and np.array_equal(again.correct(obs, actions, rewards, train=False), out)
    assert s.id in [x.id for x in client.list_sessions()]
    s.delete()
    with pytest.raises(rc.NotFound):
        client.get_session(s.id)


def test_gdrc_defaults_and_stats(client):
    rng = np.random.default_rng(1)
    obs, act, rewards = rng.normal(size=(300, 3)), rng.normal(size=(300, 1)), rng.normal(size=300)
    # The default lays bins on a lattice; Gaussian rewards have none, so they pass through.
    s = client.create_session(obs_dim=3, act_dim=1, hidden=(16,), train_steps=3)
    assert s.method == "gdrc" and s.config.bins == "lattice" and s.stats().regime is None
    out = s.correct(obs, act, rewards)
    st = s.stats()
    assert st.rounds == 1 and st.regime == "no_lattice" and st.lattice_spacing is None and st.chosen_bins is None
    assert np.array_equal(out, rewards.astype(np.float32))
    s.delete()
    # The paper's ensemble of candidates, by setting.
    s = client.create_session(obs_dim=3, act_dim=1, hidden=(16,), train_steps=3, bins="candidates")
    assert s.config.bins == "candidates" and list(s.config.candidates) == list(range(2, 19, 2))
    s.correct(obs, act, rewards)
    st = s.stats()
    assert st.rounds == 1 and len(st.votes) == 9 and sum(st.votes) == pytest.approx(1.0) and st.regime is None
    assert st.chosen_bins in st.candidates and st.reward_range is not None and st.memory_bytes > 0
    s.delete()
    with pytest.raises(rc.InvalidArgument, match="bins"):
        client.create_session(obs_dim=3, act_dim=1, bins="grid")


def test_streams_answer_in_order(client):
    s = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(16,))
    rng = np.random.default_rng(2)
    batches = [dict(zip(("obs", "actions", "rewards"), flip_data(100 + 10 * i, rng))) for i in range(5)]
    outs = list(s.correct_stream(batches))
    assert [len(o) for o in outs] == [100, 110, 120, 130, 140]
    assert s.stats().rounds == 5
    with s.stream() as stream:
        one = stream.correct(*flip_data(1, rng), train=False)
        assert one.shape == (1,)
    s.delete()


def test_streaming_round_size(client):
    s = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(16,), round_size=50)
    rng = np.random.default_rng(3)
    for step in range(1, 5):
        s.correct(*flip_data(20, rng))
        assert s.last.trained == (step == 3), step  # 60 >= 50 at the third call
    assert s.stats().pending_samples == 20
    s.delete()


def test_drc_with_a_confusion_matrix_decodes_by_likelihood(client):
    # Three states, one true reward each (bins of (0, 3)); row 1 of C peaks off its
    # diagonal, so the mode of what state 1 observes is bin 2, not its true bin 1.
    c = np.array([[0.8, 0.1, 0.1], [0.2, 0.3, 0.5], [0.1, 0.1, 0.8]])
    rng = np.random.default_rng(0)
    states = rng.integers(0, 3, 3000)
    observed_bins = np.array([rng.choice(3, p=c[y]) for y in states])
    obs, no_actions = np.eye(3)[states], np.zeros((3000, 0))
    true, observed = states + 0.5, (observed_bins + 0.5).astype(np.float32)
    corrected = {}
    for name, matrix in (("mode", None), ("likelihood", c)):
        s = client.create_session(obs_dim=3, act_dim=0, method="drc", n_bins=3, reward_range=(0, 3), hidden=(16,), lr=1e-2, confusion_matrix=matrix)
        for _ in range(5):
            s.correct(obs, no_actions, observed)
        corrected[name] = s.correct(obs, no_actions, observed, train=False)
        s.delete()
    assert np.mean(corrected["likelihood"] == true) > 0.99
    state_1 = states == 1
    assert np.all(corrected["mode"][state_1] == 2.5), "the mode sends state 1 to bin 2"
    assert np.all(corrected["mode"][~state_1] == true[~state_1])
    with pytest.raises(rc.InvalidArgument, match="confusion_matrix: only used by sr_w and drc"):
        client.create_session(obs_dim=3, act_dim=0, method="gdrc", confusion_matrix=c)


def test_errors_are_the_builtins_a_python_caller_catches(client, server):
    with pytest.raises(ValueError, match="method"):
        client.create_session(obs_dim=3, act_dim=1, method="magic")
    with pytest.raises(LookupError):
        client.get_session("no-such-session")
    s = client.create_session(obs_dim=3, act_dim=1, method="gdrc")
    with rc.Client(server.address, timeout=5) as hurried:
        session = hurried.get_session(s.id)
        # A deadline no training round can meet (a round of 4000 samples takes a tenth of a
        # second or more; 0.3 s was once enough), so the call fails on the deadline, whatever
        # the machine's speed.
        hurried.timeout = 0.001
        with pytest.raises(TimeoutError) as late:
            session.correct(np.zeros((4000, 3)), np.zeros((4000, 1)), np.arange(4000) % 3)
    assert isinstance(late.value, rc.DeadlineExceeded)
    with socket.socket() as free:
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    with rc.Client(f"127.0.0.1:{port}", timeout=2) as nobody, pytest.raises(ConnectionError):
        nobody.list_sessions()


def test_errors_carry_the_servers_message(client):
    with pytest.raises(rc.InvalidArgument, match="method"):
        client.create_session(obs_dim=3, act_dim=1, method="magic")
    with pytest.raises(rc.InvalidArgument, match="n_bins") as bad:
        client.create_session(obs_dim=3, act_dim=1, method="drc", n_bins=1, reward_range=(0, 1))
    assert bad.value.field == "n_bins", "the field comes as a google.rpc.BadRequest detail"
    # Without n_bins: the message names the method as the API spells it, not a Rust enum.
    with pytest.raises(rc.InvalidArgument) as bad:
        client.create_session(obs_dim=3, act_dim=1, method="drc", reward_range=(0, 1))
    assert bad.value.field == "n_bins" and 'required for method "drc"' in str(bad.value), str(bad.value)
    assert "Drc" not in str(bad.value), str(bad.value)
    with pytest.raises(rc.InvalidArgument, match="reward_range") as bad:
        client.create_session(obs_dim=3, act_dim=1, method="drc", n_bins=4, reward_range=(1, 0))
    assert bad.value.field == "reward_range"
    # One reward short of the observations: the rewards are named, not the observations.
    s = client.create_session(obs_dim=3, act_dim=1, method="none")
    with pytest.raises(rc.InvalidArgument) as bad:
        s.correct(np.zeros((100, 3), np.float32), np.zeros((100, 1), np.float32), np.zeros(99, np.float32))
    assert bad.value.field == "rewards" and "99 rewards for 100 rows of obs" in str(bad.value)
    # A closed client raises the package's error, not grpc's ValueError.
    closed = rc.Client(client.address)
    kept = closed.get_session(s.id)
    closed.close()
    with pytest.raises(rc.RewardCriticError, match="is closed"):
        kept.correct(np.zeros((1, 3), np.float32), np.zeros((1, 1), np.float32), np.zeros(1, np.float32))
    with pytest.raises(rc.RewardCriticError, match="is closed"):
        closed.list_sessions()
    # Messages name the method as the API does, not as the server's code spells it.
    with pytest.raises(rc.InvalidArgument) as bad:
        client.create_session(obs_dim=3, act_dim=1, method="drc", reward_range=(0, 1))
    assert bad.value.field == "n_bins" and 'method "drc"' in str(bad.value) and "Drc" not in str(bad.value)
    with pytest.raises(rc.InvalidArgument, match="singular"):
        client.create_session(obs_dim=3, act_dim=1, method="sr_w", n_bins=2, reward_range=(0, 1), confusion_matrix=[[0.5, 0.5], [0.5, 0.5]])
    s = client.create_session(obs_dim=3, act_dim=1, hidden=(8,), train_steps=1)
    rewards = np.zeros(4, np.float32)
    rewards[2] = np.nan
    with pytest.raises(rc.InvalidArgument, match="rewards: NaN at sample 2") as bad:
        s.correct(np.zeros((4, 3)), np.zeros((4, 1)), rewards)
    assert bad.value.field == "rewards"
    with pytest.raises(rc.InvalidArgument, match="obs"):
        s.correct(np.zeros((4, 2)), np.zeros((4, 1)), np.zeros(4))
    with pytest.raises(rc.InvalidArgument, match="empty batch"):
        s.correct(np.zeros((0, 3)), np.zeros((0, 1)), np.zeros(0))
    with pytest.raises(rc.ResourceExhausted, match="max batch samples"):
        s.correct(np.zeros((50001, 3)), np.zeros((50001, 1)), np.zeros(50001))
    assert s.stats().rounds == 0, "rejected calls change nothing"
    with pytest.raises(rc.NotFound):
        client.get_session("no-such-session")
    for cls in (rc.InvalidArgument, rc.NotFound, rc.Unauthenticated, rc.PermissionDenied, rc.ResourceExhausted):
        assert issubclass(cls, rc.RewardCriticError)
    s.delete()


def test_tokens_and_tenants(auth_server):
    with rc.Client(auth_server.address) as anonymous:
        with pytest.raises(rc.Unauthenticated):
            anonymous.list_sessions()
    with rc.Client(auth_server.address, token="wrong") as wrong:
        with pytest.raises(rc.Unauthenticated, match="unknown token"):
            wrong.list_sessions()
    with rc.Client(auth_server.address, token="alpha-token") as alpha, rc.Client(auth_server.address, token="beta-token") as beta:
        s = alpha.create_session(obs_dim=2, act_dim=1, hidden=(8,))
        with pytest.raises(rc.PermissionDenied):
            beta.get_session(s.id)
        assert [x.id for x in alpha.list_sessions()] == [s.id] and beta.list_sessions() == []
        s.delete()


def test_reattach_after_restart(tmp_path):
    server = Server(tmp_path / "data")
    try:
        with rc.Client(server.address) as c:
            s = c.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(16,))
            rng = np.random.default_rng(4)
            s.correct(*flip_data(300, rng))
            probe = flip_data(200, rng)
            before = s.correct(*probe, train=False)
        server.restart()
        with rc.Client(server.address) as c:
            again = c.get_session(s.id)
            assert again.stats().rounds == 1
            assert np.array_equal(again.correct(*probe, train=False), before)
    finally:
        server.stop()


def test_gdrc_default_corrects_a_flipped_discrete_reward_to_the_value_itself(client):
    """CartPole's +1 flipped to -1: GDRC finds the exact lattice (step 2) and centres its
    bins on the values, so a corrected reward is +1 exactly, not a bin edge."""
    rng = np.random.default_rng(4)
    s = client.create_session(obs_dim=4, act_dim=2, hidden=(32,), train_steps=30)
    for _ in range(3):
        obs = rng.normal(size=(2000, 4))
        act = np.eye(2)[rng.integers(0, 2, 2000)]
        observed = np.where(rng.random(2000) < 0.3, -1.0, 1.0)
        out = s.correct(obs, act, observed)
    st = s.stats()
    assert st.regime == "lattice" and st.lattice_spacing == pytest.approx(2.0, abs=1e-4) and st.lattice_confidence > 0.99
    assert (out == 1.0).mean() > 0.95, np.unique(out, return_counts=True)
    s.delete()


def test_a_held_lattice_corrects_through_rounds_that_find_none(client):
    """``lattice_hold``: after a round with a lattice, rounds of continuous rewards (none
    shows) keep correcting on it for that many rounds, then pass through."""
    rng = np.random.default_rng(5)

    def flips(rows):
        return rng.normal(size=(rows, 4)), np.eye(2)[rng.integers(0, 2, rows)], np.where(rng.random(rows) < 0.3, -1.0, 1.0)

    def continuous(rows):
        return rng.normal(size=(rows, 4)), np.eye(2)[rng.integers(0, 2, rows)], rng.uniform(-1, 1, rows)

    s = client.create_session(obs_dim=4, act_dim=2, hidden=(32,), train_steps=30, lattice_hold=2)
    assert s.config.lattice_hold == 2
    s.correct(*flips(1000))
    assert s.stats().regime == "lattice"
    seen = []
    for _ in range(3):
        obs, act, rewards = continuous(20000)
        out = s.correct(obs, act, rewards)
        seen.append((s.stats().regime, not np.array_equal(out, rewards.astype(np.float32))))
    assert seen == [("held", True), ("held", True), ("no_lattice", False)]
    s.delete()
    assert client.create_session(obs_dim=4, act_dim=2).config.lattice_hold == 0, "the default, echoed"
    assert client.create_session(obs_dim=4, act_dim=2, bins="candidates").config.lattice_hold is None
    assert client.create_session(4, 2, method="drc", n_bins=2, reward_range=(-2, 2)).config.lattice_hold is None


def test_a_margin_keeps_the_rewards_the_critic_is_unsure_of_and_counts_them(client):
    # A flip at omega 0.45 with no state signal: the critic's two probabilities stay close.
    rng = np.random.default_rng(3)
    obs, acts = rng.normal(size=(400, 3)), rng.normal(size=(400, 1))
    observed = np.where(rng.random(400) < 0.45, -1.0, 1.0)
    common = dict(method="drc", n_bins=2, reward_range=(-2, 2), hidden=(16,), train_steps=20, seed=5)
    plain = client.create_session(3, 1, **common)
    gated = client.create_session(3, 1, margin=3.0, **common)
    assert gated.config.margin == pytest.approx(3.0) and plain.config.margin == 0.0
    # One round each; same seed and data: the same critic. The round's own answer is gated too.
    trained_moved = int(np.count_nonzero(plain.correct(obs, acts, observed) != observed))
    np.testing.assert_array_equal(gated.correct(obs, acts, observed), observed)
    assert gated.last.trained and gated.last.held == trained_moved
    moved = plain.correct(obs, acts, observed, train=False)
    assert plain.last.held == 0
    changed = int(np.count_nonzero(moved != observed))
    assert changed > 0, "the mode moves some rewards"
    # Without a state signal the moves are near 50/50: reported as unsure (new bin < 2x likelier).
    assert changed * 0.9 <= plain.last.unsure <= changed, (plain.last.unsure, changed)
    kept = gated.correct(obs, acts, observed, train=False)
    np.testing.assert_array_equal(kept, observed)  # none of them 20 times likelier (e^3)
    assert gated.last.held == changed and gated.last.unsure == 0
    with pytest.raises(rc.InvalidArgument, match="margin"):
        client.create_session(3, 1, method="re", margin=0.2)
    for s in (plain, gated):
        s.delete()


def test_the_config_is_typed_and_echoes_the_settings_in_effect(client):
    flip = [[0.7, 0.3], [0.3, 0.7]]
    common = dict(method="drc", n_bins=2, reward_range=(-2, 2), confusion_matrix=flip, hidden=(16,), train_steps=5)
    s = client.create_session(3, 1, decoder="mixture", **common)
    assert isinstance(s.config, rc.SessionConfig)
    assert s.config.decoder == "mixture" and s.config.confusion_matrix == ((0.7, 0.3), (0.3, 0.7))
    assert s.config.hidden == (16,) and s.config.train_steps == 5 and s.config.round_size is None
    assert s.config.features == ("obs", "action") and s.config["n_bins"] == 2
    assert client.get_session(s.id).config == s.config, "the same settings come back from the store's echo"
    assert json.loads(json.dumps(s.config.to_dict()))["confusion_matrix"] == flip
    assert client.create_session(3, 1, **common).config.decoder == "likelihood", "the default, echoed"
    # gdrc resolves its own settings; the decoder does not apply there.
    g = client.create_session(3, 1, method="gdrc", hidden=(16,), train_steps=5)
    assert g.config.bins == "lattice" and g.config.n_bins is None and g.config.decoder == ""
    for bad in (dict(method="drc", n_bins=2, reward_range=(-2, 2), decoder="mixture"), dict(common, decoder="median")):
        with pytest.raises(rc.InvalidArgument) as refused:
            client.create_session(3, 1, **bad)
        assert refused.value.field == "decoder"



@pytest.mark.parametrize("kw", [
    dict(method="none"),
    dict(method="re"),
    dict(method="drc", n_bins=4, reward_range=(0, 4), round_size=100, replay=200),
    dict(method="gdrc"),
    dict(method="gdrc", bins="candidates", margin=0.4),
    dict(method="drc", n_bins=2, reward_range=(-2, 2), confusion_matrix=[[0.8, 0.2], [0.3, 0.7]], decoder="mixture"),
    dict(method="sr_w", n_bins=2, reward_range=(-2, 2), confusion_matrix=[[0.8, 0.2], [0.3, 0.7]]),
])
def test_a_session_config_creates_a_session_with_the_same_settings(client, kw):
    first = client.create_session(3, 1, **kw)
    again = client.create_session_from(first.config)
    assert again.id != first.id and again.config == first.config
    changed = client.create_session_from(dataclasses.replace(first.config, seed=first.config.seed + 5))
    assert changed.config == dataclasses.replace(first.config, seed=first.config.seed + 5)


def test_create_session_settings_are_keyword_only_and_positional_ones_warn(client):
    s = client.create_session(3, 1, method="drc", n_bins=4, reward_range=(0.0, 4.0), seed=5)
    assert (s.config.method, s.config.n_bins, s.config.seed) == ("drc", 4, 5)
    with pytest.warns(DeprecationWarning, match="by keyword"):
        old = client.create_session(3, 1, "drc", ("obs", "action"), 4, (0.0, 4.0), seed=5)
    assert (old.config.method, old.config.n_bins, old.config.reward_range, old.config.seed) == ("drc", 4, (0.0, 4.0), 5)
    with pytest.raises(TypeError, match="both by position and by keyword"), pytest.warns(DeprecationWarning):
        client.create_session(3, 1, "drc", method="re")
    # A session's settings round-trip through create_session_from without a warning.
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = client.create_session_from(old.config)
    assert again.config == old.config


def test_the_gated_decoder_passes_rewards_through_until_the_critic_beats_them(client):
    # The reward is the sign of the first feature, flipped at omega 0.1: the observations
    # are 90% right, and a critic must do better than that before it may move any.
    rng = np.random.default_rng(4)

    def draw(n):
        obs, acts = rng.normal(size=(n, 3)), rng.normal(size=(n, 1))
        clean = np.where(obs[:, 0] > 0, 1.0, -1.0)
        return obs, acts, np.where(rng.random(n) < 0.1, -clean, clean).astype(np.float32)

    common = dict(method="drc", n_bins=2, reward_range=(-2, 2), decoder="gated", hidden=(32,), seed=2)
    untrained = client.create_session(3, 1, train_steps=1, **common)
    assert untrained.config.decoder == "gated"
    obs, acts, observed = draw(400)
    np.testing.assert_array_equal(untrained.correct(obs, acts, observed), observed)
    st = untrained.stats()
    # One Adam step: checked on the fifth of the round it left out, it is no better than them.
    assert st.gated and st.self_check.held_out and st.self_check.samples == 80, st
    assert st.self_check.agreement <= st.self_check.break_even and 0 < st.self_check.pair_agreement <= 1
    assert untrained.history()[-1].gated
    # Trained, it corrects in the rounds whose check clears the bar (the bar itself is
    # sampled: a round may tie it), and those rounds' rewards are right more often.
    trained = client.create_session(3, 1, train_steps=150, lr=3e-3, **common)
    gains = []
    for _ in range(3):
        obs, acts, observed = draw(2000)
        fixed = trained.correct(obs, acts, observed)
        truth = np.where(obs[:, 0] > 0, 1.0, -1.0)
        gains.append((trained.stats().gated, np.mean(fixed == truth) - np.mean(observed == truth)))
    assert any(not gated for gated, _ in gains), gains
    assert all(gain > 0.05 for gated, gain in gains if not gated), gains
    assert all(gain == 0 for gated, gain in gains if gated), gains
    with pytest.raises(rc.InvalidArgument, match="gated"):
        client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), confusion_matrix=[[0.9, 0.1], [0.1, 0.9]], decoder="gated")
    for s in (untrained, trained):
        s.delete()


def test_a_config_holds_the_closed_sets_names_and_refuses_a_name_it_does_not_know(client):
    config = client.create_session(obs_dim=3, act_dim=1, method="drc", n_bins=4, reward_range=(0, 1)).config
    assert (config.method, config.features, config.loss, config.bins) == ("drc", ("obs", "action"), "plain", "")
    from reward_critic._pb import reward_critic_pb2 as pb

    newer = pb.SessionConfig(method="gdrc", obs_dim=3, act_dim=1, features=["obs", "velocity"])
    with pytest.raises(ValueError, match="feature 'velocity' is not one this client knows"):
        rc.SessionConfig.from_pb(newer)
