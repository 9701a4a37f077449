//! GDRC selector suite (issue 7): synthetic tasks with no simulator, every
//! selector and range estimate compared against DRC with the true
//! discretization (the ceiling) and the perturbed reward (the floor).
//!
//! `cargo run --release --example selector_suite -- [full|fast|lattice] [out.csv]`
//!
//! `lattice`: default GDRC (bins on the lattice) on the full suite's settings instead
//! (`SUITE_LATTICE_HOLD=h`: with that `lattice_hold`).
//!
//! Selection does not change training (every candidate trains on every round),
//! so each setting trains one GDRC ensemble per range estimate, records each
//! round's per-candidate cross-entropies and each candidate's final
//! corrections, and replays every selector's votes on those records.

use reward_critic_synthetic::suite::{run, run_lattice, settings, Noise, Setting, Size, ESTIMATES};

/// Sizes from SUITE_ROUNDS, SUITE_ROWS, SUITE_HIDDEN (defaults 12 x 3000, 96 wide).
fn size() -> Size {
    let get = |var: &str, default: usize| std::env::var(var).ok().and_then(|v| v.parse().ok()).unwrap_or(default);
    Size { rounds: get("SUITE_ROUNDS", 12), rows: get("SUITE_ROWS", 3000), hidden: get("SUITE_HIDDEN", 96) }
}

fn kind(n: u32, setting: &Setting) -> &'static str {
    match setting.noise {
        Noise::Gcm { n_r, .. } if n == n_r => "right",
        Noise::Gcm { n_r, .. } if n % n_r == 0 => "multiple",
        Noise::Gcm { .. } => "wrong",
        _ => "-",
    }
}

fn main() {
    let mode = std::env::args().nth(1).unwrap_or_else(|| "full".into());
    let out = std::env::args().nth(2);
    if mode == "lattice" {
        return lattice(out);
    }
    let settings = settings(mode == "full");
    let mut csv = String::from("noise,n_r,omega,lo,hi,dim,keys,seed,range_estimate,selector,chosen,kind,settled_round,share,mae,ceiling_share,ceiling_mae,observed_share,observed_mae\n");
    let started = std::time::Instant::now();
    for (i, s) in settings.iter().enumerate() {
        for r in run(s, size(), &ESTIMATES) {
            for (sel, o) in &r.by_selector {
                let (noise, n_r, omega) = match s.noise {
                    Noise::Gcm { n_r, omega } => ("gcm", n_r.to_string(), omega),
                    Noise::Gaussian { sigma } => ("gaussian", String::new(), sigma as f64),
                    Noise::Uniform { omega } => ("uniform", String::new(), omega),
                    Noise::RangeUniform { omega } => ("range_uniform", String::new(), omega),
                };
                let (cs, cm) = r.ceiling.map_or((String::new(), String::new()), |(a, b)| (format!("{a:.4}"), format!("{b:.4}")));
                csv += &format!(
                    "{noise},{n_r},{omega},{},{},{},{},{},{},{:?},{},{},{},{:.4},{:.4},{cs},{cm},{:.4},{:.4}\n",
                    s.lo,
                    s.hi,
                    s.dim,
                    s.keys.map_or(String::new(), |k| k.to_string()),
                    s.seed,
                    r.estimate,
                    sel,
                    o.chosen,
                    kind(o.chosen, s),
                    o.settled,
                    o.share,
                    o.mae,
                    r.observed.0,
                    r.observed.1
                );
            }
        }
        eprintln!("{}/{} settings, {:.0} s", i + 1, settings.len(), started.elapsed().as_secs_f64());
    }
    write_csv(out, &csv);
}

fn noise_of(s: &Setting) -> (&'static str, String, f64) {
    match s.noise {
        Noise::Gcm { n_r, omega } => ("gcm", n_r.to_string(), omega),
        Noise::Gaussian { sigma } => ("gaussian", String::new(), sigma as f64),
        Noise::Uniform { omega } => ("uniform", String::new(), omega),
        Noise::RangeUniform { omega } => ("range_uniform", String::new(), omega),
    }
}

/// Default GDRC on every setting of the full suite.
fn lattice(out: Option<String>) {
    let settings = settings(true);
    let mut csv = String::from(
        "noise,n_r,omega,lo,hi,dim,keys,seed,found,spacing,share,mae,ceiling_share,ceiling_mae,observed_share,observed_mae\n",
    );
    let started = std::time::Instant::now();
    for (i, s) in settings.iter().enumerate() {
        let r = run_lattice(s, size());
        let (noise, n_r, omega) = noise_of(s);
        let (cs, cm) = r.ceiling.map_or((String::new(), String::new()), |(a, b)| (format!("{a:.4}"), format!("{b:.4}")));
        csv += &format!(
            "{noise},{n_r},{omega},{},{},{},{},{},{},{},{:.4},{:.4},{cs},{cm},{:.4},{:.4}\n",
            s.lo,
            s.hi,
            s.dim,
            s.keys.map_or(String::new(), |k| k.to_string()),
            s.seed,
            r.found,
            r.spacing.map_or(String::new(), |l| format!("{l:.5}")),
            r.outcome.0,
            r.outcome.1,
            r.observed.0,
            r.observed.1
        );
        eprintln!("{}/{} settings, {:.0} s", i + 1, settings.len(), started.elapsed().as_secs_f64());
    }
    write_csv(out, &csv);
}

/// The CSV to `out`, or to stdout.
fn write_csv(out: Option<String>, csv: &str) {
    match out {
        Some(path) => std::fs::write(path, csv).expect("write csv"),
        None => print!("{csv}"),
    }
}
