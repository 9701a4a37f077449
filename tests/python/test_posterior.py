"""The posterior decoder and the self-check, against the real server: a critic that can
read the true bin from its features corrects as well as the mode or better, and a critic
that cannot (features independent of the reward) leaves the rewards as observed where the
mode makes them worse."""

import numpy as np
import pytest

import reward_critic as rc

BINS, WIDTH, OMEGA = 10, 0.6, 0.3


def rounds(rng, informative, rows=2000):
    """Rewards on 10 bins of width 0.6, the true bin a step function of obs[:, 0];
    30% replaced by a uniformly drawn bin. Without ``informative`` the critic sees
    fresh noise instead of the observation that sets the reward."""
    obs = rng.normal(size=(rows, 4)).astype(np.float32)
    true = (np.floor((obs[:, 0] + 3) / 6 * BINS).clip(0, BINS - 1) + 0.5) * WIDTH
    noisy = np.where(rng.random(rows) < OMEGA, (rng.integers(0, BINS, rows) + 0.5) * WIDTH, true).astype(np.float32)
    seen = obs if informative else rng.normal(size=(rows, 4)).astype(np.float32)
    return seen, np.zeros((rows, 1), np.float32), noisy, true


def run(client, decoder, informative, n_rounds=5):
    rng = np.random.default_rng(0)  # the same data for both decoders
    s = client.create_session(4, 1, method="drc", n_bins=BINS, reward_range=(0, BINS * WIDTH), decoder=decoder, hidden=(64, 64), seed=3)
    try:
        for _ in range(n_rounds):
            obs, act, noisy, true = rounds(rng, informative)
            answer = s.correction(obs, act, noisy, train=True)
        recovered = float(np.mean(np.abs(answer.rewards - true) < 0.05 * WIDTH))
        observed = float(np.mean(np.abs(noisy - true) < 0.05 * WIDTH))
        return recovered, observed, answer, s.stats(), s.history(), s.config
    finally:
        s.delete()


def test_a_critic_that_reads_the_reward_corrects_at_least_as_the_mode(client):
    mode, observed, _, _, _, _ = run(client, "mode", informative=True)
    posterior, observed_again, answer, stats, history, config = run(client, "posterior", informative=True)
    assert observed == observed_again and config.decoder == "posterior"
    assert mode > observed + 0.08, f"the mode recovers {mode:.3f} of rewards, observed {observed:.3f}"
    assert posterior >= mode - 0.01, f"posterior {posterior:.3f} against the mode's {mode:.3f}"
    # The check ran on fresh samples before each round trained: held out, and the noise it
    # estimates is near the perturbation's (0.3 of rewards redrawn, a tenth of those into
    # their own bin: 0.27).
    check = stats.self_check
    assert check is not None and check.held_out and check.samples == 2000
    assert check.agreement > 2 * check.base_rate and not check.guessing
    assert 0.15 < check.noise < 0.45 and 0.3 < check.temperature < 3
    assert answer.held > 0, "rewards the mode would have moved, kept by their observation"
    assert [r.self_check is not None for r in history] == [True] * 5
    assert not history[0].self_check.held_out and all(r.self_check.held_out for r in history[1:])


def test_a_critic_that_cannot_read_the_reward_leaves_it_as_observed(client):
    mode, observed, _, _, _, _ = run(client, "mode", informative=False)
    posterior, _, answer, stats, _, _ = run(client, "posterior", informative=False)
    assert mode < observed - 0.2, f"the mode recovers {mode:.3f}, observed {observed:.3f}: the case this test is about is gone"
    assert posterior >= observed - 0.01, f"posterior {posterior:.3f} against observed {observed:.3f}"
    assert stats.self_check.guessing, stats.self_check
    assert answer.held > 1000


def test_the_posterior_decoder_is_refused_where_it_does_not_apply(client):
    with pytest.raises(rc.InvalidArgument) as e:
        client.create_session(4, 1, method="re", decoder="posterior")
    assert e.value.field == "decoder"
    with pytest.raises(rc.InvalidArgument) as e:
        client.create_session(4, 1, method="gdrc", decoder="posterior", margin=0.4)
    assert e.value.field == "margin"
    with pytest.raises(rc.InvalidArgument) as e:
        client.create_session(4, 1, method="gdrc", decoder="mixture")
    assert e.value.field == "decoder"
    gdrc = client.create_session(4, 1, method="gdrc", decoder="posterior")
    assert gdrc.config.decoder == "posterior" and client.create_session(4, 1, method="gdrc").config.decoder == ""
