//! GDRC on a lattice (the default `grid`): find the spacing the perturbation
//! moves rewards along ([`super::lattice`]), lay the critic's bins on it, and
//! correct with one DRC critic. Where no lattice shows (continuous noise, clean
//! rewards) rewards pass through unchanged: no correction is better than one
//! built on bins the perturbation does not use.
//!
//! The grid is anchored once and kept while it covers the rewards, so labels
//! stay stable across rounds: the bin width follows the refined spacing, the
//! lower edge and the bin count stay. A grid that no longer covers the range
//! grows by whole steps at the end the rewards passed, and its critic keeps what
//! it learned (the old bins' head units move to their new places: a fresh critic
//! here cost Walker2d a third of its recovered rewards for several rounds). A
//! spacing that moved by more than [`RESPACE`] gets a fresh grid and critic.
//! Rewards whose positions inside a step are concentrated (discrete rewards)
//! get bins centred on them, so a reward never sits on an edge.

use serde::{Deserialize, Serialize};

use super::anchors::Anchors;
use super::classifier::{Classifier, ClassifierSettings, Corrected, Decode, RangeSource};
use super::lattice::{Lattice, PairWindows};
use super::range::RangeWindow;

/// What GDRC believes about the perturbation after its latest round.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Regime {
    /// Rewards move along a lattice: a critic on it corrects them.
    Lattice,
    /// No lattice found: rewards pass through.
    NoLattice,
    /// No lattice found this round, but one was within the session's `hold`: its
    /// critic trains on and corrects, on the grid it had.
    Held,
}

/// A spacing that moved by more than this share gets a fresh grid and critic.
const RESPACE: f64 = 0.02;
/// Bins kept free at each end of a new grid, for rewards beyond those seen.
const HEADROOM: i64 = 1;
/// At most this many bins (a finer lattice is treated as none).
pub(crate) const MAX_BINS: i64 = 256;
/// Phase concentration above which bins are centred on the rewards.
const DISCRETE_PHASE: f64 = 0.9;
/// Pair differences kept per source (20 rounds of 4000).
const PAIR_WINDOW: usize = 80_000;
/// Values the pair windows hold at most, over every source (for the memory bound).
pub(crate) const PAIR_WINDOW_VALUES: usize = PAIR_WINDOW * super::lattice::PAIR_SOURCES.len();

/// The critic's bins: `n` of width `spacing` from `lo`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    pub lo: f64,
    pub n: u32,
    pub spacing: f64,
}

impl Grid {
    fn hi(&self) -> f64 {
        self.lo + self.n as f64 * self.spacing
    }

    fn covers(&self, lo: f64, hi: f64) -> bool {
        self.lo <= lo && hi <= self.hi()
    }

    /// This grid grown by whole steps (and [`HEADROOM`]) at the ends that do not
    /// cover `[lo, hi]`, with the bins added below and above; `None` when it would
    /// need too many bins.
    fn extended(&self, lo: f64, hi: f64) -> Option<(Grid, u32, u32)> {
        let steps = |gap: f64| if gap > 0.0 { (gap / self.spacing).ceil() as i64 + HEADROOM } else { 0 };
        let (below, above) = (steps(self.lo - lo), steps(hi - self.hi()));
        let n = self.n as i64 + below + above;
        let grid = Grid { lo: self.lo - below as f64 * self.spacing, n: n as u32, spacing: self.spacing };
        ((1..=MAX_BINS).contains(&n) && grid.covers(lo, hi)).then_some((grid, below as u32, above as u32))
    }

    /// A grid of `spacing` over `[lo, hi]`, centred on `rewards` when their
    /// positions inside a step agree; `None` when it would need too many bins.
    fn new(spacing: f64, lo: f64, hi: f64, rewards: impl Iterator<Item = f32>) -> Option<Grid> {
        let (mut c, mut s, mut count) = (0.0, 0.0, 0usize);
        for r in rewards {
            let a = std::f64::consts::TAU * r as f64 / spacing;
            c += a.cos();
            s += a.sin();
            count += 1;
        }
        let concentration = (c * c + s * s).sqrt() / count.max(1) as f64;
        let offset = if concentration >= DISCRETE_PHASE {
            // Bin centres at the rewards' common position: edges half a step off.
            spacing * (s.atan2(c) / std::f64::consts::TAU - 0.5)
        } else {
            lo
        };
        // Saturating: rewards far from zero next to a fine spacing must not wrap.
        let first = (((lo - offset) / spacing).floor() as i64).saturating_sub(HEADROOM);
        let last = (((hi - offset) / spacing).floor() as i64).saturating_add(HEADROOM);
        let n = last.saturating_sub(first).saturating_add(1);
        let grid = Grid { lo: offset + first as f64 * spacing, n: n as u32, spacing };
        // A grid that does not cover the rewards (precision lost far from zero) is none.
        ((1..=MAX_BINS).contains(&n) && grid.covers(lo, hi)).then_some(grid)
    }
}

/// What a round does with the critic of the grid before it.
#[derive(Clone, Copy)]
enum Carry {
    /// The grid still covers the rewards: the same critic trains on.
    Keep,
    /// The rewards outgrew the grid: the critic gains the bins added at its ends.
    Extend { below: u32, above: u32 },
    /// A new grid: a fresh critic.
    Fresh,
}

#[derive(Clone, Debug)]
pub struct LatticeGdrc {
    pub(crate) input: usize,
    pub(crate) hidden: Vec<usize>,
    pub(crate) settings: ClassifierSettings,
    /// Recent observed rewards: their min and max bound the grid.
    pub(crate) rewards: RangeWindow,
    /// A known range replaces the window's min and max.
    pub(crate) known_range: Option<(f32, f32)>,
    pub(crate) pairs: PairWindows,
    /// The latest round's estimate (`None`: no lattice).
    pub(crate) lattice: Option<Lattice>,
    pub(crate) grid: Option<Grid>,
    /// The DRC critic on `grid`.
    pub(crate) critic: Option<Classifier>,
    /// Whether the latest round found a lattice; `None` before the first round.
    pub(crate) regime: Option<Regime>,
    /// Rounds in a row without a lattice that keep the last one (`Bins::Lattice`).
    pub(crate) hold: u32,
    /// Rounds in a row that found no lattice, up to the latest.
    pub(crate) missed: u32,
}

impl LatticeGdrc {
    pub fn new(
        input: usize,
        hidden: Vec<usize>,
        settings: ClassifierSettings,
        range_window: usize,
        known_range: Option<(f32, f32)>,
        hold: u32,
    ) -> Self {
        LatticeGdrc {
            input,
            hidden,
            settings,
            rewards: RangeWindow::new(range_window),
            known_range,
            pairs: PairWindows::new(PAIR_WINDOW),
            lattice: None,
            grid: None,
            critic: None,
            regime: None,
            hold,
            missed: 0,
        }
    }

    fn range(&self) -> (f64, f64) {
        let (lo, hi) = self.known_range.or_else(|| self.rewards.estimate(Default::default(), 0.0, 100.0)).expect("a round ran");
        (lo as f64, hi as f64)
    }

    /// A critic for `grid` (fresh weights).
    pub(crate) fn critic_for(&self, grid: &Grid) -> Classifier {
        Classifier::new(self.input, self.hidden.clone(), vec![grid.n], self.settings, range_of(grid), Decode::of(&self.settings))
    }

    /// One round: update the estimate, then train and correct on the lattice,
    /// or pass the rewards through where there is none. `None` when `stop` was
    /// set during training. Only the last `fresh` samples are new: those alone
    /// enter the reward window and the pair windows.
    pub fn fit_round(
        &mut self,
        x: &[f32],
        rewards: &[f32],
        fresh: usize,
        anchors: &Anchors,
        stop: &dyn Fn() -> bool,
    ) -> Option<Corrected> {
        let old = rewards.len() - fresh.min(rewards.len());
        self.rewards.push(&rewards[old..]);
        self.pairs.push_round(&x[old * self.input..], self.input, &rewards[old..]);
        let (lo, hi) = self.range();
        self.lattice = self.pairs.lattice(hi - lo);
        self.missed = if self.lattice.is_some() { 0 } else { self.missed.saturating_add(1) };
        // A round that finds no lattice keeps the last grid while within the hold: on
        // exploration data the search misses rounds of a lattice it finds in others.
        let held = self.grid.filter(|_| self.lattice.is_none() && self.missed <= self.hold && self.critic.is_some());
        let Some(spacing) = self.lattice.map(|l| l.spacing).or(held.map(|g| g.spacing)) else {
            self.regime = Some(Regime::NoLattice);
            return Some(Corrected::unheld(rewards.to_vec()));
        };
        // The grid is kept while its spacing holds, grown (with its critic) where the
        // rewards outgrew it, and laid afresh, with a fresh critic, otherwise.
        let respaced = self.grid.filter(|g| (spacing / g.spacing - 1.0).abs() <= RESPACE).map(|g| Grid { spacing, ..g });
        let carried = respaced.and_then(|g| match g.covers(lo, hi) {
            true => Some((g, Carry::Keep)),
            false => g.extended(lo, hi).map(|(grown, below, above)| (grown, Carry::Extend { below, above })),
        });
        let (grid, carry) = match carried {
            Some((g, carry)) => (Some(g), carry),
            None => (Grid::new(spacing, lo, hi, self.rewards.rewards()), Carry::Fresh),
        };
        let Some(grid) = grid else {
            self.regime = Some(Regime::NoLattice);
            self.lattice = None;
            return Some(Corrected::unheld(rewards.to_vec()));
        };
        match (carry, self.critic.as_mut()) {
            (Carry::Keep, Some(_)) => {}
            (Carry::Extend { below, above }, Some(critic)) => critic.extend_bins(below, above, self.settings.seed),
            (_, old) => {
                // The noise the self-check measured is the perturbation's, not the old grid's.
                let check = old.and_then(|c| c.check);
                let mut critic = self.critic_for(&grid);
                critic.check = check;
                self.critic = Some(critic);
            }
        }
        self.grid = Some(grid);
        self.regime = Some(if held.is_some() { Regime::Held } else { Regime::Lattice });
        let critic = self.critic.as_mut().expect("set above");
        critic.range_source = range_of(&grid);
        critic.fit_round(x, rewards, fresh, anchors, stop)
    }

    /// Corrects with the lattice critic, or passes through in the no-lattice regime.
    pub fn correct(&self, x: &[f32], rewards: &[f32]) -> Corrected {
        match (&self.regime, &self.critic) {
            (Some(Regime::Lattice | Regime::Held), Some(c)) => {
                c.correct(x, rewards).unwrap_or_else(|| Corrected::unheld(rewards.to_vec()))
            }
            _ => Corrected::unheld(rewards.to_vec()),
        }
    }

    pub fn memory_bytes(&self) -> usize {
        let critic = self.critic.as_ref().map_or(0, |c| 3 * 4 * c.ensemble.params().len());
        critic + 4 * (self.rewards.len() + self.pairs.len())
    }
}

fn range_of(grid: &Grid) -> RangeSource {
    RangeSource::Known(grid.lo as f32, grid.hi() as f32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::critic::config::{Decoding, Loss, Selector};
    use reward_critic_synthetic::{KeyedGcmTask, Samples};

    fn features(s: &Samples) -> Vec<f32> {
        s.obs.chunks_exact(3).zip(s.actions.chunks_exact(1)).flat_map(|(o, a)| o.iter().chain(a).copied()).collect()
    }

    fn lattice_gdrc() -> LatticeGdrc {
        let settings = ClassifierSettings {
            lr: 1e-3,
            steps: 20,
            loss: Loss::Plain,
            selector: Selector::Paper,
            vote_decay: 0.9,
            clip_outliers: false,
            decoding: Decoding::Mode { margin: 0.0 },
            seed: 3,
        };
        LatticeGdrc::new(4, vec![16], settings, 100_000, None, 0)
    }

    #[test]
    fn a_grid_the_rewards_outgrow_grows_and_keeps_its_critic() {
        // Rewards on a lattice of 0.5 over [0, 2), then, with new states, over [0, 3).
        let mut gdrc = lattice_gdrc();
        let first = KeyedGcmTask::new(3, 1, 40, 4, 0.3, 0.0, 2.0, 9).round(600);
        gdrc.fit_round(&features(&first), &first.observed, 600, &Anchors::default(), &|| false).unwrap();
        let before = gdrc.grid.expect("a lattice on repeated keys");
        assert!((before.spacing - 0.5).abs() < 1e-3, "{before:?}");
        let wider = KeyedGcmTask::new(3, 1, 40, 6, 0.3, 0.0, 3.0, 10).round(600);
        let mut x = features(&first);
        x.extend(features(&wider));
        let rewards: Vec<f32> = first.observed.iter().chain(&wider.observed).copied().collect();
        gdrc.fit_round(&x, &rewards, 600, &Anchors::default(), &|| false).unwrap();
        let after = gdrc.grid.expect("the lattice holds");
        let added_below = ((before.lo - after.lo) / before.spacing).round();
        assert!(after.n > before.n && after.hi() >= 3.0, "{before:?} -> {after:?}");
        assert!(
            ((before.lo - after.lo) / before.spacing - added_below).abs() < 1e-6,
            "grown by whole steps: {before:?} -> {after:?}"
        );
        let critic = gdrc.critic.as_ref().unwrap();
        assert_eq!(critic.adam.step, 40, "the critic trained on (a fresh one would have taken 20 steps)");
        assert_eq!(critic.candidates, vec![after.n]);
    }

    #[test]
    fn a_held_lattice_corrects_through_rounds_that_find_none() {
        // A lattice on repeated keys, then rounds of continuous rewards, in which no
        // lattice shows: held for `hold` rounds, then rewards pass through.
        let lattice = KeyedGcmTask::new(3, 1, 40, 4, 0.3, 0.0, 2.0, 9).round(600);
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(4);
        let continuous: Vec<(Vec<f32>, Vec<f32>)> = (0..4)
            .map(|_| {
                use rand::RngExt;
                let x: Vec<f32> = (0..4 * 6000).map(|_| rng.random_range(-1.0f32..1.0)).collect();
                let r: Vec<f32> = (0..6000).map(|_| rng.random_range(0.0f32..2.0)).collect();
                (x, r)
            })
            .collect();
        let regimes = |hold: u32| {
            let mut gdrc = lattice_gdrc();
            gdrc.hold = hold;
            gdrc.fit_round(&features(&lattice), &lattice.observed, 600, &Anchors::default(), &|| false).unwrap();
            let mut seen = vec![(gdrc.regime, false)];
            for (x, r) in &continuous {
                let out = gdrc.fit_round(x, r, r.len(), &Anchors::default(), &|| false).unwrap();
                assert_eq!(gdrc.correct(x, r), out, "correct() answers as the round did");
                seen.push((gdrc.regime, out.rewards != *r));
            }
            seen
        };
        let (lat, none, held) = (Some(Regime::Lattice), Some(Regime::NoLattice), Some(Regime::Held));
        assert_eq!(regimes(0), vec![(lat, false), (none, false), (none, false), (none, false), (none, false)]);
        assert_eq!(regimes(2), vec![(lat, false), (held, true), (held, true), (none, false), (none, false)]);
    }

    #[test]
    fn discrete_rewards_sit_at_bin_centres() {
        // CartPole's {-1, +1} on a step of 2: edges at even numbers.
        let rewards = [1.0f32, -1.0, 1.0, 1.0];
        let g = Grid::new(2.0, -1.0, 1.0, rewards.iter().copied()).unwrap();
        for r in [-1.0, 1.0] {
            let pos = (r - g.lo) / g.spacing;
            assert!((pos - pos.floor() - 0.5).abs() < 1e-9, "{g:?}");
        }
        assert!(g.covers(-1.0, 1.0) && g.n == 4, "{g:?}");
    }

    #[test]
    fn continuous_rewards_keep_the_observed_low_edge() {
        let rewards: Vec<f32> = (0..100).map(|i| i as f32 * 0.0371).collect();
        let g = Grid::new(0.6, 0.0, 3.67, rewards.iter().copied()).unwrap();
        assert!((g.lo - -0.6).abs() < 1e-9 && g.covers(0.0, 3.67), "{g:?}");
        assert!(Grid::new(1e-3, 0.0, 3.67, rewards.iter().copied()).is_none(), "too many bins");
        assert!(Grid::new(1e-3, 1e30, 1e30, [1e30f32].into_iter()).is_none(), "far from zero: no wrap, no grid");
    }
}
