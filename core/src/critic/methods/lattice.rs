//! GDRC's lattice estimate: the spacing `l_r` along which a perturbation moves
//! rewards, found from the observed rewards alone.
//!
//! Why: a GCM-like perturbation moves a reward by whole bins, `r~ - r = l_r k`
//! for an integer `k`, so DRC's correction `r^ = r~ + l (y^ - y~)` is exact
//! whenever the critic's bin width `l` is `l_r`, whatever the grid's offset. The
//! range and the candidate bin counts matter only through `l`.
//!
//! How: take pairs of samples whose true rewards are likely close (consecutive
//! samples, nearest neighbours in feature space, neighbours in the order of a
//! robust quadratic fit of the reward, and each sample with that fit itself).
//! Their observed differences are `d = delta + l_r j` with `delta` small. For a spacing `l`, score the pairs with `|d| >= l / 2`
//! (the ones that jumped at least one lattice step) by `mean cos(2 pi d / l)`:
//! near 1 at `l = l_r` when `delta << l_r`, near 0 for continuous noise. The
//! best-scoring spacing on a log grid is refined by least squares over the
//! pairs' lattice steps. The score at the refined spacing is the confidence.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use super::linalg::solve_in_place;
use crate::nn::{add_squared_differences, cos_turns_sum};

/// A spacing found in the data, with how sure the estimate is.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Lattice {
    /// The lattice spacing `l_r`.
    pub spacing: f64,
    /// Mean `cos(2 pi d / l)` over the pairs that jumped (1: an exact lattice).
    pub confidence: f64,
    /// Which pairs found it.
    pub pairs: PairSource,
}

/// Where the pairs of (probably) equal true rewards come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PairSource {
    /// Consecutive samples (consecutive env steps of one trajectory).
    Consecutive,
    /// Each sample and its nearest neighbour in standardised feature space.
    Neighbour,
    /// Neighbours in the order of a robust (Tukey biweight) least-squares fit of
    /// the reward on the features and their squares: with the perturbation's
    /// jumps down-weighted, the fit tracks the clean reward, so neighbours in its
    /// order have nearly equal true rewards.
    FitOrder,
    /// Each sample and the robust fit's prediction for it: `r~ - fit`. Half the
    /// noise of a fit-order pair (one fit error, not the difference of two), so
    /// it shows finer lattices; the fit order stays for where the fit is biased.
    FitResidual,
}

pub const PAIR_SOURCES: [PairSource; 4] =
    [PairSource::Consecutive, PairSource::Neighbour, PairSource::FitOrder, PairSource::FitResidual];

/// A lattice is accepted at this confidence or above.
pub const MIN_CONFIDENCE: f64 = 0.15;
/// A spacing coarser than a quarter of the observed span must be exact (e.g.
/// CartPole's {-1, +1}): ordinary reward changes look like a coarse lattice.
const COARSE_SHARE: f64 = 0.25;
/// A lattice this confident is exact (every jumping pair on it): it needs no check
/// in jumps of two steps and may be coarse.
const EXACT_CONFIDENCE: f64 = 0.9;
/// Finest spacing searched: the span over this many steps.
const MAX_STEPS: f64 = 64.0;
/// Coarse spacings tried between `span` and `span / MAX_STEPS`, geometrically: a
/// ratio of 64^(1/319), about 1.3% apart.
const GRID: usize = 320;
/// Diffs scored on the grid (the most recent); the refinement uses all.
const SCORED: usize = 8000;
/// Fewest jumping pairs a spacing needs before its score counts.
const MIN_JUMPS: usize = 40;
/// Rows whose neighbours are searched per round (the most recent).
pub(crate) const NEIGHBOUR_ROWS: usize = 4096;
/// Points of the fine search around a coarse candidate ([`best_near`]): the coarse
/// grid is geometric with ratio `r`, so its neighbours lie a factor `r` apart; 41
/// points over `+-(r - 1)` put the fine step near 5% of that gap, well inside the
/// quarter-step basin from which [`refine`] converges.
const FINE_POINTS: usize = 40;
/// A pair counts as on the lattice within this share of a step of a lattice point
/// ([`refine`]): half a step would assign every pair to some point; a quarter keeps
/// the pairs of neighbouring points apart while noise stays below a quarter step.
const ON_LATTICE: f64 = 0.25;
/// Scores this close to the best count as tied when the coarsest spacing is picked:
/// an exact lattice scores 1 at `l` and at every `l / m`, and sampling makes the
/// tied scores differ in the second decimal.
const TIED_SCORE: f64 = 0.02;
/// Multiples of the found spacing tried, coarsest first ([`estimate`]): with a tiny
/// perturbation step every `l / m` scores as well as `l`, and the coarsest multiple
/// that still scores nearly as well gives the same correction with fewer bins.
const MULTIPLES: [f64; 3] = [4.0, 3.0, 2.0];
/// How close (in factor) the fine search around a multiple looks.
const MULTIPLE_WIDTH: f64 = 0.02;
/// A multiple replaces the spacing when it keeps this share of its score.
const MULTIPLE_KEEPS: f64 = 0.9;

/// Differences of observed rewards over pairs from `source`, for a round of
/// `rewards` with features `x` (`[rows, width]`).
pub fn pair_differences(source: PairSource, x: &[f32], width: usize, rewards: &[f32]) -> Vec<f32> {
    let fit = uses_fit(source).then(|| robust_fit(&standardised(x, width), width, rewards));
    differences(source, x, width, rewards, fit.as_deref())
}

fn uses_fit(source: PairSource) -> bool {
    matches!(source, PairSource::FitOrder | PairSource::FitResidual)
}

/// [`pair_differences`] given the round's robust fit (needed by the fit sources).
fn differences(source: PairSource, x: &[f32], width: usize, rewards: &[f32], fit: Option<&[f64]>) -> Vec<f32> {
    let rows = rewards.len();
    match source {
        PairSource::Consecutive => rewards.windows(2).map(|w| w[1] - w[0]).collect(),
        PairSource::Neighbour => {
            let from = rows.saturating_sub(NEIGHBOUR_ROWS);
            let z = standardised(&x[from * width..], width);
            nearest_neighbours(&z, width).into_iter().enumerate().map(|(i, j)| rewards[from + i] - rewards[from + j]).collect()
        }
        PairSource::FitOrder => {
            let fit = fit.expect("fit sources get the fit");
            let mut order: Vec<usize> = (0..rows).collect();
            order.sort_by(|&a, &b| fit[a].total_cmp(&fit[b]));
            order.windows(2).map(|w| rewards[w[1]] - rewards[w[0]]).collect()
        }
        PairSource::FitResidual => {
            let fit = fit.expect("fit sources get the fit");
            rewards.iter().zip(fit).map(|(&r, &f)| (r as f64 - f) as f32).collect()
        }
    }
}

/// Columns scaled to zero mean and unit variance (constant columns to zero).
pub(crate) fn standardised(x: &[f32], width: usize) -> Vec<f32> {
    let rows = x.len() / width.max(1);
    let mut z = x.to_vec();
    for c in 0..width {
        let col = || x.iter().skip(c).step_by(width).map(|&v| v as f64);
        let mean = col().sum::<f64>() / rows as f64;
        let sd = (col().map(|v| (v - mean).powi(2)).sum::<f64>() / rows as f64).sqrt();
        let scale = if sd > 1e-12 { 1.0 / sd } else { 0.0 };
        for v in z.iter_mut().skip(c).step_by(width) {
            *v = ((*v as f64 - mean) * scale) as f32;
        }
    }
    z
}

/// For each row, the index of its nearest other row (squared Euclidean; the lowest
/// index on a tie). One row's distances to all rows are summed a feature at a time
/// over a column-major copy, so the sums run across rows in vector lanes (a
/// row-by-row loop spent a sixth of a default GDRC round here) and add the same
/// terms in the same order as that loop: the neighbours are the same.
pub(crate) fn nearest_neighbours(z: &[f32], width: usize) -> Vec<usize> {
    if width == 0 {
        return Vec::new();
    }
    let rows = z.len() / width;
    let mut columns = vec![0.0f32; rows * width];
    for (r, row) in z.chunks_exact(width).enumerate() {
        for (c, &v) in row.iter().enumerate() {
            columns[c * rows + r] = v;
        }
    }
    let mut dist = vec![0.0f32; rows];
    (0..rows)
        .map(|i| {
            dist.fill(0.0);
            for (&a, column) in z[i * width..(i + 1) * width].iter().zip(columns.chunks_exact(rows)) {
                add_squared_differences(&mut dist, a, column);
            }
            let mut best = (f32::INFINITY, if i == 0 { 1.min(rows - 1) } else { 0 });
            for (j, &d) in dist.iter().enumerate() {
                if j != i && d < best.0 {
                    best = (d, j);
                }
            }
            best.1
        })
        .collect()
}

/// Most terms a fit may have; wider features fall back to a linear fit, then to none.
const MAX_FIT_TERMS: usize = 161;
/// Reweighting passes of the robust fit.
const FIT_PASSES: usize = 30;
/// Tukey's biweight constant (95% efficiency under Gaussian noise).
const TUKEY: f64 = 4.685;
/// Each pass shrinks the biweight's scale by this factor...
const ANNEAL: f64 = 0.8;
/// ...down to this share of the residuals' MAD scale.
const ANNEAL_FLOOR: f64 = 0.05;

/// The prediction of `y` by an iteratively reweighted least-squares fit on
/// `[x, x^2, 1]` with Tukey's biweight, its scale annealed from the residuals'
/// MAD scale down. Rewards the perturbation moved get weight 0, so the fit
/// follows the unperturbed ones: with a fixed MAD scale that needs them to be
/// the majority; the shrinking scale makes the fit seek the conditional mode,
/// which the unperturbed rewards hold even when most rewards moved (GCM at
/// omega 0.5-0.7: the replay suite's Reacher and Walker2d settings that a MAD
/// scale missed). `x` should be standardised.
fn robust_fit(x: &[f32], width: usize, y: &[f32]) -> Vec<f64> {
    let k = if 2 * width < MAX_FIT_TERMS {
        2 * width + 1
    } else if width < MAX_FIT_TERMS {
        width + 1
    } else {
        return y.iter().map(|&v| v as f64).collect();
    };
    let terms = |r: usize, out: &mut [f64]| {
        let row = &x[r * width..(r + 1) * width];
        for (c, o) in out.iter_mut().enumerate() {
            *o = if c == k - 1 {
                1.0
            } else if c < width {
                row[c] as f64
            } else {
                (row[c - width] as f64).powi(2)
            };
        }
    };
    if y.is_empty() {
        return Vec::new();
    }
    let mut weights = vec![1.0f64; y.len()];
    let mut fit = vec![0.0f64; y.len()];
    let mut t = vec![0.0f64; k];
    let mut scale = 0.0;
    for pass in 0..FIT_PASSES {
        let mut ata = vec![0.0f64; k * k];
        let mut aty = vec![0.0f64; k];
        let mut total = 0.0;
        for (r, (&yr, &w)) in y.iter().zip(&weights).enumerate() {
            if w == 0.0 {
                continue;
            }
            terms(r, &mut t);
            total += w;
            for a in 0..k {
                let wa = w * t[a];
                aty[a] += wa * yr as f64;
                for b in a..k {
                    ata[a * k + b] += wa * t[b];
                }
            }
        }
        if total == 0.0 {
            break; // the scale left no row: keep the previous pass's fit
        }
        for a in 0..k {
            for b in 0..a {
                ata[a * k + b] = ata[b * k + a];
            }
            ata[a * k + a] += 1e-6 * total.max(1.0);
        }
        let coef = solve(ata, aty, k);
        for (r, f) in fit.iter_mut().enumerate() {
            terms(r, &mut t);
            *f = t.iter().zip(&coef).map(|(a, b)| a * b).sum();
        }
        let mut abs: Vec<f64> = y.iter().zip(&fit).map(|(&v, f)| (v as f64 - f).abs()).collect();
        let mid = abs.len() / 2;
        let mad = *abs.select_nth_unstable_by(mid, f64::total_cmp).1;
        let mad_scale = TUKEY * mad / 0.6745;
        scale = if pass == 0 { mad_scale } else { (scale * ANNEAL).max(ANNEAL_FLOOR * mad_scale) }.max(1e-9);
        for ((w, &v), f) in weights.iter_mut().zip(y).zip(&fit) {
            let u = (v as f64 - f) / scale;
            *w = if u.abs() < 1.0 { (1.0 - u * u).powi(2) } else { 0.0 };
        }
    }
    fit
}

/// `a x = b` for `k` unknowns; a singular system gives zeros.
fn solve(a: Vec<f64>, mut b: Vec<f64>, k: usize) -> Vec<f64> {
    if solve_in_place(a, k, &mut b, 1, 1e-300) {
        b
    } else {
        vec![0.0; k]
    }
}

/// Mean `cos(2 pi d / l)` over the pairs with `|d| >= l / 2` (the ones that
/// jumped at least one step), and their count.
fn score(diffs: &[f32], l: f64) -> (f64, usize) {
    score_beyond(diffs, l, 0.5)
}

/// Mean `cos(2 pi d / l)` over the pairs with `|d| >= steps * l`, and their count.
fn score_beyond(diffs: &[f32], l: f64, steps: f64) -> (f64, usize) {
    // The search scores ~16M pairs a round: in vector lanes, not libm's scalar cos.
    let (sum, n) = cos_turns_sum(diffs, 1.0 / l, steps * l);
    (if n > 0 { sum / n as f64 } else { f64::NAN }, n)
}

/// The best-scoring spacing near `l` (within a factor `1 +- width`), on a fine grid.
fn best_near(diffs: &[f32], l: f64, width: f64, min_jumps: usize) -> Option<(f64, f64)> {
    (0..=FINE_POINTS)
        .map(|i| l * (1.0 - width + 2.0 * width * i as f64 / FINE_POINTS as f64))
        .filter_map(|c| {
            let (s, n) = score(diffs, c);
            (n >= min_jumps && s.is_finite()).then_some((c, s))
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

/// Least-squares spacing over the pairs' lattice steps `j = round(d / l)`,
/// iterated from `l` (pairs within a quarter step of the lattice only).
fn refine(diffs: &[f32], mut l: f64) -> f64 {
    for _ in 0..5 {
        let (mut dj, mut jj) = (0.0, 0.0);
        for &d in diffs {
            let d = d as f64;
            let j = (d / l).round();
            if j != 0.0 && (d - j * l).abs() < ON_LATTICE * l {
                dj += d * j;
                jj += j * j;
            }
        }
        if jj == 0.0 {
            break;
        }
        l = dj / jj;
    }
    l
}

/// The lattice in `diffs` (most recent last), if any, for rewards spanning `span`.
pub fn estimate(diffs: &[f32], span: f64, source: PairSource) -> Option<Lattice> {
    if !(span.is_finite() && span > 0.0) || diffs.is_empty() {
        return None;
    }
    let scored = &diffs[diffs.len().saturating_sub(SCORED)..];
    let min_jumps = MIN_JUMPS.max(scored.len() / 100);
    let ratio = MAX_STEPS.powf(1.0 / (GRID - 1) as f64);
    let grid: Vec<(f64, f64)> = (0..GRID)
        .map(|i| span / ratio.powi(i as i32))
        .filter_map(|l| {
            let (s, n) = score(scored, l);
            (n >= min_jumps && s.is_finite()).then_some((l, s))
        })
        .collect();
    let best = grid.iter().map(|g| g.1).fold(f64::NEG_INFINITY, f64::max);
    // The coarsest of the (near-)best: an exact lattice scores 1 at every `l_r / m`.
    let (coarse, _) = *grid.iter().find(|g| g.1 >= best - TIED_SCORE)?;
    let (mut l, s) = best_near(scored, coarse, ratio - 1.0, min_jumps)?;
    // With tiny `delta` every `l_r / m` scores as well as `l_r`: prefer the
    // coarsest multiple that scores nearly as well (fewer bins, same correction).
    for m in MULTIPLES {
        if let Some((lm, sm)) = best_near(scored, m * l, MULTIPLE_WIDTH, min_jumps) {
            if lm <= span && sm >= MULTIPLE_KEEPS * s {
                l = lm;
                break;
            }
        }
    }
    let l = refine(diffs, l);
    let (confidence, jumps) = score(diffs, l);
    // Unless exact, the lattice must show in jumps of two steps or more as well:
    // a single step scoring well can be the edge of a bounded change distribution.
    let exact = confidence >= EXACT_CONFIDENCE;
    let steps_ok = exact || multi_at(diffs, l).is_some_and(|m| m >= MIN_CONFIDENCE);
    let coarse_ok = l <= COARSE_SHARE * span || exact;
    (jumps >= MIN_JUMPS && confidence >= MIN_CONFIDENCE && steps_ok && coarse_ok && l.is_finite() && l > 0.0).then_some(Lattice {
        spacing: l,
        confidence,
        pairs: source,
    })
}

/// Mean `cos(2 pi d / l)` over the pairs that jumped two steps or more, if
/// there are enough of them.
fn multi_at(diffs: &[f32], l: f64) -> Option<f64> {
    let (s, n) = score_beyond(diffs, l, 1.5);
    (n >= MIN_JUMPS).then_some(s)
}

/// Pair differences of recent rounds, per source, and the best lattice they show.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct PairWindows {
    capacity: usize,
    pub(crate) diffs: Vec<VecDeque<f32>>,
}

impl PairWindows {
    pub fn new(capacity: usize) -> Self {
        PairWindows { capacity, diffs: vec![VecDeque::new(); PAIR_SOURCES.len()] }
    }

    /// Adds one round's pairs of every source.
    pub fn push_round(&mut self, x: &[f32], width: usize, rewards: &[f32]) {
        // One fit serves both fit sources.
        let fit = robust_fit(&standardised(x, width), width, rewards);
        for (window, &source) in self.diffs.iter_mut().zip(&PAIR_SOURCES) {
            window.extend(differences(source, x, width, rewards, uses_fit(source).then_some(&fit[..])));
            let overflow = window.len().saturating_sub(self.capacity);
            window.drain(..overflow);
        }
    }

    /// Restores one source's window.
    pub fn set(&mut self, source: usize, diffs: &[f32]) {
        self.diffs[source] = diffs.iter().copied().collect();
    }

    pub fn len(&self) -> usize {
        self.diffs.iter().map(VecDeque::len).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The most confident lattice over all sources.
    pub fn lattice(&self, span: f64) -> Option<Lattice> {
        self.diffs
            .iter()
            .zip(&PAIR_SOURCES)
            .filter_map(|(w, &source)| estimate(&w.iter().copied().collect::<Vec<f32>>(), span, source))
            .max_by(|a, b| a.confidence.total_cmp(&b.confidence))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A slowly drifting true reward, moved by whole steps of `l` with probability `omega`.
    fn walk(l: f64, omega: f64, rows: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut r = 0.0f64;
        let mut truth = Vec::new();
        let mut observed = Vec::new();
        for _ in 0..rows {
            r = (r + rng.random_range(-0.05..0.05) * l).clamp(-3.0 * l, 3.0 * l);
            let k = if rng.random::<f64>() < omega { rng.random_range(-3i32..=3) } else { 0 };
            truth.push(r as f32);
            observed.push((r + l * k as f64) as f32);
        }
        (truth, observed)
    }

    fn span(v: &[f32]) -> f64 {
        let (lo, hi) = v.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &r| (a.min(r), b.max(r)));
        (hi - lo) as f64
    }

    #[test]
    fn finds_the_spacing_of_whole_step_noise() {
        for (l, omega) in [(0.6, 0.3), (0.6, 0.7), (1.7, 0.1)] {
            let (_, observed) = walk(l, omega, 8000, 1);
            let d = pair_differences(PairSource::Consecutive, &[], 0, &observed);
            let est = estimate(&d, span(&observed), PairSource::Consecutive).expect("a lattice");
            assert!((est.spacing / l - 1.0).abs() < 0.003, "l {l} omega {omega}: {est:?}");
            assert!(est.confidence > 0.5, "{est:?}");
        }
    }

    #[test]
    fn continuous_noise_and_clean_rewards_show_no_lattice() {
        let (truth, _) = walk(1.0, 0.0, 8000, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let gaussian: Vec<f32> =
            truth.iter().map(|&r| r + rng.random_range(-0.5f32..0.5) + rng.random_range(-0.5f32..0.5)).collect();
        for rewards in [&truth, &gaussian] {
            let d = pair_differences(PairSource::Consecutive, &[], 0, rewards);
            assert_eq!(estimate(&d, span(rewards), PairSource::Consecutive), None);
        }
    }

    #[test]
    fn exact_coarse_lattice_is_kept_and_harmonics_lose() {
        // CartPole flipped: {-1, +1}, one step of 2 spans everything.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let r: Vec<f32> = (0..4000).map(|_| if rng.random::<f64>() < 0.3 { -1.0 } else { 1.0 }).collect();
        let d = pair_differences(PairSource::Consecutive, &[], 0, &r);
        let est = estimate(&d, 2.0, PairSource::Consecutive).unwrap();
        assert!((est.spacing - 2.0).abs() < 1e-6 && est.confidence > 0.99, "{est:?}");
    }

    /// The row-by-row search [`nearest_neighbours`] replaced, as the reference.
    fn nearest_neighbours_by_rows(z: &[f32], width: usize) -> Vec<usize> {
        let rows = z.len() / width;
        (0..rows)
            .map(|i| {
                let a = &z[i * width..(i + 1) * width];
                let mut best = (f32::INFINITY, if i == 0 { 1.min(rows - 1) } else { 0 });
                for (j, b) in z.chunks_exact(width).enumerate() {
                    let d: f32 = a.iter().zip(b).map(|(p, q)| (p - q) * (p - q)).sum();
                    if j != i && d < best.0 {
                        best = (d, j);
                    }
                }
                best.1
            })
            .collect()
    }

    #[test]
    fn nearest_neighbours_match_the_row_by_row_search_ties_included() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for (rows, width) in [(1, 3), (2, 1), (37, 5), (500, 22), (1000, 1)] {
            // Coarse values, so many distances tie and the tie rule is exercised.
            let z: Vec<f32> = (0..rows * width).map(|_| rng.random_range(0..4) as f32 * 0.5).collect();
            assert_eq!(nearest_neighbours(&z, width), nearest_neighbours_by_rows(&z, width), "{rows}x{width}");
            let z: Vec<f32> = (0..rows * width).map(|_| rng.random_range(-3.0f32..3.0)).collect();
            assert_eq!(nearest_neighbours(&z, width), nearest_neighbours_by_rows(&z, width), "{rows}x{width}");
        }
    }

    #[test]
    fn neighbours_and_fit_order_pair_equal_rewards() {
        // Repeated states: the nearest neighbour is a copy, so d is exactly l k.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let keys: Vec<[f32; 2]> = (0..50).map(|_| [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]).collect();
        let (mut x, mut r) = (Vec::new(), Vec::new());
        for _ in 0..3000 {
            let key = keys[rng.random_range(0..keys.len())];
            let k = if rng.random::<f64>() < 0.4 { rng.random_range(-2i32..=2) } else { 0 };
            x.extend_from_slice(&key);
            r.push(key[0] + 2.0 * key[1] + 0.75 * k as f32);
        }
        for source in [PairSource::Neighbour, PairSource::FitOrder] {
            let d = pair_differences(source, &x, 2, &r);
            let est = estimate(&d, span(&r), source).unwrap_or_else(|| panic!("{source:?}"));
            assert!((est.spacing / 0.75 - 1.0).abs() < 0.002, "{source:?} {est:?}");
        }
    }

    /// `rows` samples of `y = 1 + 2 x0 - x1^2` on `[-1, 1)^2`, each moved by `moved`:
    /// features, clean rewards, observed rewards.
    fn quadratic(rows: usize, seed: u64, moved: impl Fn(&mut ChaCha8Rng) -> f32) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut x, mut clean, mut y) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..rows {
            let (a, b): (f32, f32) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            let r = 1.0 + 2.0 * a - b * b;
            x.extend_from_slice(&[a, b]);
            clean.push(r);
            y.push(r + moved(&mut rng));
        }
        (x, clean, y)
    }

    fn worst_error(fit: &[f64], clean: &[f32]) -> f64 {
        fit.iter().zip(clean).map(|(f, &c)| (f - c as f64).abs()).fold(0.0, f64::max)
    }

    #[test]
    fn robust_fit_follows_the_unperturbed_majority() {
        // 30% of the samples moved far: the fit ignores them.
        let (x, clean, y) =
            quadratic(2000, 6, |rng| if rng.random::<f64>() < 0.3 { 5.0 * rng.random_range(1i32..4) as f32 } else { 0.0 });
        let worst = worst_error(&robust_fit(&x, 2, &y), &clean);
        assert!(worst < 1e-3, "{worst}");
    }

    #[test]
    fn annealed_fit_follows_the_unperturbed_mode_when_most_rewards_moved() {
        // 65% moved up by 1-5 whole steps of 0.75 (each step 13%, unmoved 35%):
        // the unmoved rewards are a minority but the conditional mode.
        let (x, clean, y) =
            quadratic(4000, 7, |rng| if rng.random::<f64>() < 0.65 { 0.75 * rng.random_range(1i32..=5) as f32 } else { 0.0 });
        let worst = worst_error(&robust_fit(&x, 2, &y), &clean);
        assert!(worst < 1e-3, "{worst}");
        let d = pair_differences(PairSource::FitResidual, &x, 2, &y);
        let est = estimate(&d, span(&y), PairSource::FitResidual).expect("a lattice");
        assert!((est.spacing / 0.75 - 1.0).abs() < 0.002 && est.confidence > 0.9, "{est:?}");
    }
}
