//! A slice of the selector suite (`examples/selector_suite.rs`, recorded in
//! `benchmarks/README.md`): fails if the candidate ensemble's default settings
//! (`bins = "candidates"`: its selector and range estimate) lose ground against the
//! paper's (rule and 1/99 percentiles), or fall far from DRC with the true
//! discretization. It does not run the default GDRC, which works on the lattice.

use reward_critic::critic::{CandidateBins, RangeEstimate, Selector};
use reward_critic_synthetic::suite::{run, settings, Estimate, Setting, Size};

#[test]
fn the_candidate_ensembles_defaults_stay_near_the_drc_ceiling_and_ahead_of_the_papers_settings() {
    let defaults = CandidateBins::default();
    let default_estimate: Estimate = ("default", defaults.range_estimate, defaults.range_percentiles);
    let paper_estimate: Estimate = ("paper", RangeEstimate::Percentile, (1.0, 99.0));
    let size = Size { rounds: 12, rows: 3000, hidden: 96 };
    // Three settings of the recorded suite (same seeds): n_r = 10 and 6 with
    // continuous features (d = 12), n_r = 8 with 100 repeated keys, omega 0.5.
    let slice: Vec<Setting> = settings(true).into_iter().filter(|s| [28, 16, 23].contains(&s.seed)).collect();
    assert_eq!(slice.len(), 3);
    let (mut aligned, mut gap, mut lead) = (0, 0.0, 0.0);
    for setting in &slice {
        let results = run(setting, size, &[default_estimate, paper_estimate]);
        let outcome = |r: usize, sel: Selector| results[r].by_selector.iter().find(|(s, _)| *s == sel).unwrap().1.clone();
        let ours = outcome(0, defaults.selector);
        let papers = outcome(1, Selector::Paper);
        let ceiling = results[0].ceiling.unwrap().0;
        eprintln!(
            "{:?}: default chose {} ({:.3} recovered), paper's settings {} ({:.3}), ceiling {ceiling:.3}",
            setting.noise, ours.chosen, ours.share, papers.chosen, papers.share
        );
        aligned += setting.aligned(ours.chosen).is_some() as usize;
        gap += (ceiling - ours.share) / slice.len() as f64;
        lead += (ours.share - papers.share) / slice.len() as f64;
    }
    // Recorded with the suite: all 3 aligned (10, 12, 16), recovery 0.934 / 0.951 /
    // 1.000 against ceilings 0.931 / 0.934 / 1.000, the paper's settings 0.446 /
    // 0.634 / 0.619.
    assert!(aligned >= 2, "default chose n_r or a multiple in {aligned} of 3");
    assert!(gap < 0.1, "default recovers {gap:.3} less than the DRC ceiling on average");
    assert!(lead > 0.15, "default recovers only {lead:.3} more than the paper's settings on average");
}
