//! Decoding with the observed reward (`decoding = "posterior"`), and the self-check
//! it rests on.
//!
//! The paper's correction, the mode of the critic's distribution `p` of observed
//! bins, ignores the one thing the caller said about this sample: its observed
//! bin `k~`. Under symmetric noise of strength `omega` over `n` bins (`a = 1 -
//! omega` on the diagonal of `C`, `b = omega / (n - 1)` elsewhere) a calibrated
//! critic predicts `p = b + (a - b) P`, with `P` the distribution of the true bin,
//! so `P_y ~ max(p_y - b, 0)` and the Bayes choice of the true bin is
//! `argmax_y P_y C[y][k~]`: the observed bin unless some `y` has `P_y b > P_k~ a`.
//! A sharp critic (`P` one-hot) moves every reward it disagrees with, as the mode
//! does; a flat one keeps the observation, which the mode does not.
//!
//! `omega` comes from the self-check: before a round trains, the committed critic
//! predicts the round's fresh samples (held out: it never saw them), and the share
//! whose observed bin is its mode is `(1 - omega) acc + b (1 - acc)` for a critic
//! whose mode is the true bin with probability `acc`. Taking `acc = 1` gives
//! `omega = 1 - agreement`, exact for a right critic and too high for a weak one,
//! which a too-high omega lets move more. So the agreement that sets omega is the
//! one on the critic's most confident fifth of the samples, where `acc` is nearest
//! 1 (for a sharp critic every fifth agrees alike). Two guards follow from the check:
//! the critic's probabilities are calibrated on it (one temperature, fitted to the
//! held-out observed bins: a critic that memorised its noisy labels is overconfident
//! on new samples), and a critic whose agreement is no better than the base rate
//! (always naming the most frequent bin) is guessing, and moves nothing.
//!
//! The same check gates the mode decoder with `decoder = "gated"`: a critic whose held-out
//! agreement is at or below [`SelfCheck::break_even`] is no more often right than the
//! observations it would replace, and its corrections keep every reward. A new critic
//! (a session's first round, a GDRC grid laid afresh) leaves the last fifth of its first
//! round's fresh samples out of training and checks itself on them. That is the harm of
//! a fresh critic it stops (the first rounds, a new grid), measured in
//! `benchmarks/README.md`.
//!
//! Where it is weak (measured in `benchmarks/README.md`): the symmetric model does
//! not fit GCM's uneven rows. A strong critic's `p` is its true bin's row of `C`,
//! whose heavy entries survive the uniform deconvolution and keep noisy
//! observations, and the noise floor underestimates omega on a grid wider than the
//! noise's bins (GDRC's lattice). So it is opt-in: for critics whose self-check
//! shows them weak, where the mode was measured to do harm.

use serde::{Deserialize, Serialize};

use super::classifier::argmax;

/// How well the committed critic predicted a round's observed bins.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SelfCheck {
    /// Share of the checked samples whose observed bin is the critic's mode.
    pub agreement: f64,
    /// Share of the most frequent observed bin among them: what a critic that
    /// ignores its input reaches. A critic at or below it is guessing.
    pub base_rate: f64,
    /// Samples checked.
    pub samples: u64,
    /// True: the critic had not trained on them (the round's fresh samples, checked
    /// before it trained; in a new critic's first round, the fifth of them it left out
    /// of training). False: a first round too small to leave a fifth out, checked on
    /// what it trained on, which flatters it (the gate stays shut).
    pub held_out: bool,
    /// The temperature that calibrates the critic's logits on the checked samples
    /// (minimum negative log-likelihood of their observed bins; 1 in-sample).
    pub temperature: f64,
    /// The agreement on the [`CONFIDENT_SHARE`] of the samples the critic is surest
    /// of (largest top-two logit gap): what the noise estimate uses.
    pub confident_agreement: f64,
    /// `(n - 1)` times the mean over samples of the median probability the calibrated
    /// critic gives the bins other than its mode: the noise floor `b` it predicts.
    pub floor_noise: f64,
    /// Share of the checked samples whose observed bin is that of their nearest
    /// neighbour among them (standardised features): how often two observations of
    /// (nearly) one state agree, the break-even point without a noise model. Below it
    /// where neighbours' true bins differ. 0: not measured (`decoder = "gated"` only
    /// measures it; older session files).
    #[serde(default)]
    pub pair_agreement: f64,
}

/// Standard errors by which the check's agreement must beat the break-even point.
pub const GATE_Z: f64 = 2.0;

/// The share of checked samples, the critic's surest, whose agreement sets the noise.
pub const CONFIDENT_SHARE: f64 = 0.2;

impl SelfCheck {
    /// The check of one critic's logits (`[rows, n]`) against the observed bins.
    pub fn measure(logits: &[f32], observed: &[u32], held_out: bool) -> Option<SelfCheck> {
        if observed.is_empty() {
            return None;
        }
        let n = logits.len() / observed.len();
        let mut counts = vec![0u64; n];
        let mut agree = 0u64;
        // (top-two gap, agreed) per sample: the gap orders the critic's confidence.
        let mut sure: Vec<(f32, bool)> = Vec::with_capacity(observed.len());
        for (row, &k) in logits.chunks_exact(n).zip(observed) {
            let mode = argmax(row);
            let agreed = mode == k as usize;
            agree += u64::from(agreed);
            counts[(k as usize).min(n - 1)] += 1;
            let second = row.iter().enumerate().filter(|&(i, _)| i != mode).map(|(_, &l)| l).fold(f32::NEG_INFINITY, f32::max);
            sure.push((row[mode] - second, agreed));
        }
        sure.sort_by(|a, b| b.0.total_cmp(&a.0));
        let top = ((sure.len() as f64 * CONFIDENT_SHARE).ceil() as usize).clamp(1, sure.len());
        let confident_agreement = sure[..top].iter().filter(|s| s.1).count() as f64 / top as f64;
        let total = observed.len() as f64;
        let temperature = if held_out { calibrate(logits, observed, n) } else { 1.0 };
        let floor_noise = if n > 1 { (n - 1) as f64 * median_off_mode(logits, n, temperature) } else { 0.0 };
        Some(SelfCheck {
            agreement: agree as f64 / total,
            base_rate: *counts.iter().max().expect("n >= 1") as f64 / total,
            samples: observed.len() as u64,
            held_out,
            temperature,
            confident_agreement,
            floor_noise,
            pair_agreement: 0.0,
        })
    }

    /// The critic does no better than naming the most frequent bin: trust it with nothing.
    pub fn guessing(&self) -> bool {
        self.agreement <= self.base_rate
    }

    /// The agreement at which the critic's mode is right as often as the observation:
    /// under symmetric noise of strength `omega` over `n` bins a critic right with
    /// probability `acc` agrees `(1 - omega) acc + b (1 - acc)` (`b = omega / (n - 1)`),
    /// so at `acc = 1 - omega` it agrees `(1 - omega)^2 + omega b`, which is also how
    /// often two observations of one true bin agree. `omega` is `1 - confident_agreement`
    /// (too high for a weak critic, which lowers the bar), so the observed
    /// [`SelfCheck::pair_agreement`] raises it where that is higher: any noise whose
    /// off-diagonal mass is uneven (GCM's) makes two observations agree more than the
    /// symmetric formula says.
    pub fn break_even(&self, n: usize) -> f64 {
        let omega = 1.0 - self.confident_agreement;
        let symmetric = (1.0 - omega).powi(2) + omega * omega / (n.max(2) - 1) as f64;
        symmetric.max(self.pair_agreement)
    }

    /// The critic's mode is right more often than the observations, by this check:
    /// its agreement is above the break-even point by [`GATE_Z`] standard errors of an
    /// agreement over this many samples (80 checked samples could pass by chance, 4000
    /// need 1.5 points at an agreement of 0.5). The mode decoder corrects only then
    /// (`critic::methods::classifier`). A critic that names the most frequent bin
    /// everywhere (`guessing`) may pass: where the true reward is constant (CartPole's
    /// +1, flipped) that is the right answer, and two observations agree less.
    pub fn beats_observations(&self, n: usize) -> bool {
        let se = (self.agreement * (1.0 - self.agreement) / self.samples.max(1) as f64).sqrt();
        self.agreement > self.break_even(n) + GATE_Z * se
    }

    /// The noise strength this agreement implies over `n` bins, kept below the
    /// uninformative `(n - 1) / n` (where the observation says nothing).
    pub fn noise(&self, n: usize) -> f64 {
        let most = (n as f64 - 1.0) / n as f64;
        (1.0 - self.confident_agreement).min(self.floor_noise).clamp(0.0, most * 0.999)
    }
}

/// The mean over rows of the median of `softmax(row / t)` over the bins but the mode.
fn median_off_mode(logits: &[f32], n: usize, t: f64) -> f64 {
    let rows = logits.len() / n;
    let mut others = Vec::with_capacity(n);
    let total: f64 = logits
        .chunks_exact(n)
        .map(|row| {
            let mode = argmax(row);
            let max = row[mode] as f64;
            let sum: f64 = row.iter().map(|&l| ((l as f64 - max) / t).exp()).sum();
            others.clear();
            others.extend(row.iter().enumerate().filter(|&(i, _)| i != mode).map(|(_, &l)| ((l as f64 - max) / t).exp() / sum));
            others.sort_by(f64::total_cmp);
            let m = others.len();
            if m % 2 == 1 {
                others[m / 2]
            } else {
                (others[m / 2 - 1] + others[m / 2]) / 2.0
            }
        })
        .sum();
    total / rows.max(1) as f64
}

/// Temperatures searched, in log space: from sharpening 5x to flattening 100x.
const TEMPERATURES: (f64, f64) = (0.2, 100.0);

/// The temperature `t` minimising the mean negative log-likelihood of the observed
/// bins under `softmax(logits / t)`: a golden-section search on `ln t`, where that
/// likelihood is unimodal for all practical purposes.
fn calibrate(logits: &[f32], observed: &[u32], n: usize) -> f64 {
    let nll = |log_t: f64| -> f64 {
        let inv = (-log_t).exp();
        let total: f64 = logits
            .chunks_exact(n)
            .zip(observed)
            .map(|(row, &k)| {
                let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
                let sum: f64 = row.iter().map(|&l| ((l as f64 - max) * inv).exp()).sum();
                sum.ln() - (row[(k as usize).min(n - 1)] as f64 - max) * inv
            })
            .sum();
        total / observed.len() as f64
    };
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    let (mut lo, mut hi) = (TEMPERATURES.0.ln(), TEMPERATURES.1.ln());
    let (mut a, mut b) = (hi - phi * (hi - lo), lo + phi * (hi - lo));
    let (mut fa, mut fb) = (nll(a), nll(b));
    // 24 steps shrink the bracket (ln 500 wide) by 0.618^24: ln t to within 1e-4.
    for _ in 0..24 {
        if fa < fb {
            hi = b;
            (b, fb) = (a, fa);
            a = hi - phi * (hi - lo);
            fa = nll(a);
        } else {
            lo = a;
            (a, fa) = (b, fb);
            b = lo + phi * (hi - lo);
            fb = nll(b);
        }
    }
    ((lo + hi) / 2.0).exp()
}

/// The Bayes choice of the true bin from the critic's distribution `probs` of
/// observed bins and the observed bin `observed`, under symmetric noise `omega`
/// over `probs.len()` bins. Ties keep the observation.
pub fn posterior_bin(probs: &[f32], observed: usize, omega: f64) -> usize {
    let n = probs.len();
    let (stay, leave) = (1.0 - omega, omega / (n as f64 - 1.0));
    let weight = |y: usize| f64::from(probs[y]).max(leave) - leave;
    let mut best = (observed, weight(observed) * stay);
    for y in (0..n).filter(|&y| y != observed) {
        let score = weight(y) * leave;
        if score > best.1 {
            best = (y, score);
        }
    }
    best.0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The distribution of observed bins a calibrated critic predicts for true-bin
    /// distribution `truth` under symmetric noise `omega`.
    fn observed_of(truth: &[f64], omega: f64) -> Vec<f32> {
        let n = truth.len() as f64;
        let (a, b) = (1.0 - omega, omega / (n - 1.0));
        truth.iter().map(|&t| (b + (a - b) * t) as f32).collect()
    }

    #[test]
    fn a_sharp_critic_moves_what_it_disagrees_with() {
        // The truth is bin 2 for certain; every observation goes there.
        let p = observed_of(&[0.0, 0.0, 1.0, 0.0, 0.0], 0.4);
        for observed in 0..5 {
            assert_eq!(posterior_bin(&p, observed, 0.4), 2, "observed {observed}");
        }
    }

    #[test]
    fn a_flat_critic_keeps_the_observation_the_mode_would_move() {
        // The critic barely prefers bin 1 (truth 0.3 against 0.2 elsewhere):
        // the mode moves everything to 1, the posterior keeps each observation.
        let p = observed_of(&[0.2, 0.3, 0.2, 0.15, 0.15], 0.3);
        for observed in 0..5 {
            assert_eq!(posterior_bin(&p, observed, 0.3), observed, "observed {observed}");
        }
    }

    #[test]
    fn the_observation_wins_where_its_posterior_does() {
        // Truth 0.9 on bin 0, 0.1 on bin 1, omega 0.5 over 3 bins (a 0.5, b 0.25):
        // an observed 1 has posterior 0.1 * 0.5 against 0.9 * 0.25 for bin 0: moves.
        let p = observed_of(&[0.9, 0.1, 0.0], 0.5);
        assert_eq!(posterior_bin(&p, 1, 0.5), 0);
        // Truth 0.6 / 0.4: 0.4 * 0.5 = 0.2 against 0.6 * 0.25 = 0.15: stays.
        let p = observed_of(&[0.6, 0.4, 0.0], 0.5);
        assert_eq!(posterior_bin(&p, 1, 0.5), 1);
        // No noise: nothing ever moves.
        assert_eq!(posterior_bin(&[0.01, 0.99], 0, 0.0), 0);
    }

    #[test]
    fn calibration_finds_the_temperature_that_made_the_logits() {
        // Logits 4x too sharp: observed bins drawn from softmax(z), the critic says 4 z.
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (mut logits, mut observed) = (Vec::new(), Vec::new());
        for _ in 0..4000 {
            let z: Vec<f64> = (0..5).map(|_| rng.random::<f64>() * 3.0).collect();
            let total: f64 = z.iter().map(|v| v.exp()).sum();
            let (mut u, mut k) = (rng.random::<f64>() * total, 0);
            while k < 4 && u > z[k].exp() {
                u -= z[k].exp();
                k += 1;
            }
            observed.push(k as u32);
            logits.extend(z.iter().map(|&v| (4.0 * v) as f32));
        }
        let t = calibrate(&logits, &observed, 5);
        assert!((t - 4.0).abs() < 0.5, "temperature {t}");
    }

    #[test]
    fn the_check_counts_agreement_and_the_base_rate() {
        // Three rows of two bins: modes 1, 0, 1; observed 1, 1, 1.
        let logits = [0.0f32, 1.0, 2.0, 0.0, -1.0, 3.0];
        let check = SelfCheck::measure(&logits, &[1, 1, 1], true).unwrap();
        assert!((check.agreement - 2.0 / 3.0).abs() < 1e-12 && check.base_rate == 1.0 && check.samples == 3);
        assert!(check.guessing(), "2/3 against always naming bin 1");
        // The surest row (gap 4, row 3) agrees: the noise estimate is 0.
        assert_eq!((check.confident_agreement, check.noise(2)), (1.0, 0.0));
        let none = SelfCheck { confident_agreement: 0.0, floor_noise: 1.0, ..check };
        assert!(none.noise(2) < 0.5, "below the uninformative 1/2");
        assert!(SelfCheck::measure(&[], &[], true).is_none());
    }

    #[test]
    fn the_break_even_point_is_where_the_mode_is_as_often_right_as_the_observation() {
        // Symmetric noise 0.1 over 10 bins: an observation is right 0.9 of the time, and a
        // critic right with probability acc agrees 0.9 acc + (0.1 / 9)(1 - acc).
        let check = |agreement: f64| SelfCheck {
            agreement,
            base_rate: 0.1,
            samples: 1000,
            held_out: true,
            temperature: 1.0,
            confident_agreement: 0.9,
            floor_noise: 0.1,
            pair_agreement: 0.0,
        };
        let agrees = |acc: f64| 0.9 * acc + 0.1 / 9.0 * (1.0 - acc);
        assert!((check(0.5).break_even(10) - agrees(0.9)).abs() < 1e-12);
        assert!(check(agrees(1.0)).beats_observations(10), "a right critic corrects");
        // 0.03 above the bar: enough over 1000 samples (2 standard errors: 0.023), not over 100 (0.073).
        let above = check(agrees(0.9) + 0.03);
        assert!(above.beats_observations(10) && !SelfCheck { samples: 100, ..above }.beats_observations(10));
        assert!(!check(agrees(0.85)).beats_observations(10), "right 85% against the observations' 90%");
        assert!(!check(agrees(0.9)).beats_observations(10), "a tie keeps the observations");
        // Neighbours' observations agree more than the formula says: the bar is theirs.
        let paired = SelfCheck { pair_agreement: 0.95, ..check(0.93) };
        assert_eq!(paired.break_even(10), 0.95);
        assert!(check(0.93).beats_observations(10) && !paired.beats_observations(10));
        // A constant reward flipped at 0.3: naming +1 everywhere agrees 0.7, as often as
        // the most frequent bin, and beats two observations' 0.7^2 + 0.3^2.
        let constant = SelfCheck { base_rate: 0.7, confident_agreement: 0.7, pair_agreement: 0.58, ..check(0.7) };
        assert!(constant.guessing() && constant.beats_observations(2));
    }
}
