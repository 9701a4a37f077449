//! A fast slice of the selector suite (`examples/selector_suite.rs`, recorded in
//! `benchmarks/README.md`): fails if the default GDRC selector and range
//! estimate lose ground against the paper's rule, or fall far from DRC with the
//! true discretization.

use reward_critic::critic::{CriticConfig, Method, RangeEstimate, Selector};
use reward_critic::synthetic::suite::{run, Estimate, Noise, Setting, Size};

#[test]
fn default_selector_finds_n_r_where_the_papers_rule_does_not() {
    let defaults = CriticConfig::new(Method::Gdrc, 1, 1);
    let default_estimate: Estimate = ("default", defaults.range_estimate, defaults.range_percentiles);
    let paper_estimate: Estimate = ("paper", RangeEstimate::Percentile, (1.0, 99.0));
    let size = Size { rounds: 12, rows: 3000, hidden: 96 };
    let (mut default_aligned, mut paper_aligned, mut gap, mut lead) = (0, 0, 0.0, 0.0);
    let n_rs = [4, 6, 8];
    for (i, &n_r) in n_rs.iter().enumerate() {
        let setting =
            Setting { noise: Noise::Gcm { n_r, omega: 0.3 }, lo: -5.0, hi: 7.0, dim: 8, keys: Some(100), seed: 100 + i as u64 };
        let results = run(&setting, size, &[default_estimate, paper_estimate]);
        let outcome = |r: usize, sel: Selector| results[r].by_selector.iter().find(|(s, _)| *s == sel).unwrap().1.clone();
        let ours = outcome(0, defaults.selector);
        let theirs = outcome(1, Selector::Paper);
        let ceiling = results[0].ceiling.unwrap().0;
        eprintln!(
            "n_r {n_r}: default chose {} ({:.3} recovered), paper chose {} ({:.3}), ceiling {ceiling:.3}",
            ours.chosen, ours.share, theirs.chosen, theirs.share
        );
        default_aligned += setting.aligned(ours.chosen).is_some() as usize;
        paper_aligned += setting.aligned(theirs.chosen).is_some() as usize;
        gap += (ceiling - ours.share) / n_rs.len() as f64;
        lead += (ours.share - theirs.share) / n_rs.len() as f64;
    }
    // Recorded when this test was written: default 2 of 3 (4, 12; wrong 10 for 8),
    // paper 1 of 3; mean recovery 0.912 against 0.755; 0.088 below the ceiling.
    assert!(default_aligned >= 2 && default_aligned >= paper_aligned, "default {default_aligned} vs paper {paper_aligned} of 3");
    assert!(lead > 0.05, "default recovers only {lead:.3} more than the paper's rule on average");
    assert!(gap < 0.15, "default recovers {gap:.3} less than the DRC ceiling on average");
}
