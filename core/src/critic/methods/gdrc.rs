//! GDRC on a lattice (the default `grid`): find the spacing the perturbation
//! moves rewards along ([`super::lattice`]), lay the critic's bins on it, and
//! correct with one DRC critic. Where no lattice shows (continuous noise, clean
//! rewards) rewards pass through unchanged: no correction is better than one
//! built on bins the perturbation does not use.
//!
//! The grid is anchored once and kept while it covers the rewards, so labels
//! stay stable across rounds: the bin width follows the refined spacing, the
//! lower edge and the bin count stay. A grid that no longer covers the range
//! (or a spacing that moved by more than [`RESPACE`]) gets a fresh critic.
//! Rewards whose positions inside a step are concentrated (discrete rewards)
//! get bins centred on them, so a reward never sits on an edge.

use serde::{Deserialize, Serialize};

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
}

impl LatticeGdrc {
    pub fn new(
        input: usize,
        hidden: Vec<usize>,
        settings: ClassifierSettings,
        range_window: usize,
        known_range: Option<(f32, f32)>,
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
    pub fn fit_round(&mut self, x: &[f32], rewards: &[f32], fresh: usize, stop: &dyn Fn() -> bool) -> Option<Corrected> {
        let old = rewards.len() - fresh.min(rewards.len());
        self.rewards.push(&rewards[old..]);
        self.pairs.push_round(&x[old * self.input..], self.input, &rewards[old..]);
        let (lo, hi) = self.range();
        self.lattice = self.pairs.lattice(hi - lo);
        let Some(lattice) = self.lattice else {
            self.regime = Some(Regime::NoLattice);
            return Some(Corrected::unheld(rewards.to_vec()));
        };
        let keep = self.grid.filter(|g| {
            let moved = (lattice.spacing / g.spacing - 1.0).abs();
            let respaced = Grid { spacing: lattice.spacing, ..*g };
            moved <= RESPACE && respaced.covers(lo, hi)
        });
        let grid = match keep {
            Some(g) => Some(Grid { spacing: lattice.spacing, ..g }),
            None => Grid::new(lattice.spacing, lo, hi, self.rewards.rewards()),
        };
        let Some(grid) = grid else {
            self.regime = Some(Regime::NoLattice);
            self.lattice = None;
            return Some(Corrected::unheld(rewards.to_vec()));
        };
        if keep.is_none() || self.critic.is_none() {
            // The noise the self-check measured is the perturbation's, not the old grid's.
            let check = self.critic.as_ref().and_then(|c| c.check);
            let mut critic = self.critic_for(&grid);
            critic.check = check;
            self.critic = Some(critic);
        }
        self.grid = Some(grid);
        self.regime = Some(Regime::Lattice);
        let critic = self.critic.as_mut().expect("set above");
        critic.range_source = range_of(&grid);
        critic.fit_round(x, rewards, fresh, stop)
    }

    /// Corrects with the lattice critic, or passes through in the no-lattice regime.
    pub fn correct(&self, x: &[f32], rewards: &[f32]) -> Corrected {
        match (&self.regime, &self.critic) {
            (Some(Regime::Lattice), Some(c)) => c.correct(x, rewards).unwrap_or_else(|| Corrected::unheld(rewards.to_vec())),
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
