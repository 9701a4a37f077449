//! A batch of samples and its one check against a session's config.
//!
//! [`Batch::check`] (or [`Samples::check`] for owned samples) is the only place
//! that checks shapes and values; it returns a [`Checked`] batch, and the inner
//! paths (training, inference, the streaming buffer) take only that. So a
//! request is checked once, however many layers it passes through.

use super::rounds::Samples;
use crate::critic::config::{CriticConfig, Feature};
use crate::critic::error::{invalid, InvalidArgument};

/// How many batches [`Batch::check`] has checked in this process (feature
/// `check-count`, for the test that counts one check per request).
#[cfg(feature = "check-count")]
static CHECKS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Batches checked so far in this process (feature `check-count`).
#[cfg(feature = "check-count")]
pub fn checks_run() -> u64 {
    CHECKS.load(std::sync::atomic::Ordering::SeqCst)
}

/// Samples `(s, a, r~[, s'])` as row-major float32 arrays.
#[derive(Clone, Copy, Debug)]
pub struct Batch<'a> {
    /// `[B, obs_dim]`.
    pub obs: &'a [f32],
    /// `[B, act_dim]` (discrete actions one-hot).
    pub actions: &'a [f32],
    /// `[B]` observed (perturbed) rewards.
    pub rewards: &'a [f32],
    /// `[B, obs_dim]`, required when the features include `next_obs`.
    pub next_obs: Option<&'a [f32]>,
    /// `[B]`: rows whose reward is known to be right (trusted anchors). A trusted
    /// row's reward is its true value: it is returned as given, never trains the
    /// critic as a noisy label, and is kept as an anchor (`critic::methods::anchors`).
    pub trusted: Option<&'a [bool]>,
}

impl<'a> Batch<'a> {
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Checks shapes and values against `config`: the one check a batch gets.
    ///
    /// # Errors
    /// Empty batch, a shape mismatch, a missing `next_obs`, or a NaN/Inf (naming
    /// the field, sample and element).
    pub fn check(self, config: &CriticConfig) -> Result<Checked<'a>, InvalidArgument> {
        #[cfg(feature = "check-count")]
        CHECKS.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        self.validate(config)?;
        Ok(Checked(self))
    }

    fn validate(&self, config: &CriticConfig) -> Result<(), InvalidArgument> {
        let rows = self.len();
        if rows == 0 {
            return Err(invalid("rewards", "empty batch"));
        }
        check_shape("obs", self.obs, rows, config.obs_dim)?;
        check_shape("actions", self.actions, rows, config.act_dim)?;
        match self.next_obs {
            Some(next) => check_shape("next_obs", next, rows, config.obs_dim)?,
            None if config.features.contains(&Feature::NextObs) => {
                return Err(invalid("next_obs", "required: the session's features include next_obs"));
            }
            None => {}
        }
        if let Some(t) = self.trusted {
            if t.len() != rows {
                return Err(invalid("trusted", format!("{} flags for {rows} rewards (one per reward)", t.len())));
            }
        }
        check_finite("rewards", self.rewards, 1)?;
        check_finite("obs", self.obs, config.obs_dim)?;
        check_finite("actions", self.actions, config.act_dim)?;
        if let Some(next) = self.next_obs {
            check_finite("next_obs", next, config.obs_dim)?;
        }
        Ok(())
    }

    /// Whether row `i` is trusted.
    pub fn is_trusted(&self, i: usize) -> bool {
        self.trusted.is_some_and(|t| t[i])
    }

    /// Whether any row is trusted.
    pub fn any_trusted(&self) -> bool {
        self.trusted.is_some_and(|t| t.iter().any(|&b| b))
    }

    /// How many rows are trusted.
    pub fn trusted_count(&self) -> u64 {
        self.trusted.map_or(0, |t| t.iter().filter(|&&b| b).count() as u64)
    }

    /// The critic input `[B, feature_dim]`: the config's features concatenated.
    pub fn features(&self, config: &CriticConfig) -> Vec<f32> {
        let rows = self.len();
        let mut x = Vec::with_capacity(rows * config.feature_dim());
        for i in 0..rows {
            for f in &config.features {
                let (src, w) = match f {
                    Feature::Obs => (self.obs, config.obs_dim),
                    Feature::Action => (self.actions, config.act_dim),
                    Feature::NextObs => (self.next_obs.unwrap_or(&[]), config.obs_dim),
                };
                x.extend_from_slice(&src[i * w..(i + 1) * w]);
            }
        }
        x
    }
}

/// A batch that passed [`Batch::check`] against its session's config. Only the
/// check (and, inside the crate, samples taken from checked batches) makes one.
#[derive(Clone, Copy, Debug)]
pub struct Checked<'a>(Batch<'a>);

impl<'a> Checked<'a> {
    /// Samples that were checked when they arrived (the streaming buffer).
    pub(crate) fn prechecked(batch: Batch<'a>) -> Self {
        Checked(batch)
    }

    pub fn batch(&self) -> &Batch<'a> {
        &self.0
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Whether the batch's shapes are `config`'s (O(1), no values read): the inner
    /// paths assert it, so a batch checked against another config fails loudly.
    pub(crate) fn fits(&self, config: &CriticConfig) -> bool {
        let (b, rows) = (&self.0, self.0.len());
        b.obs.len() == rows * config.obs_dim
            && b.actions.len() == rows * config.act_dim
            && (!config.features.contains(&Feature::NextObs) || b.next_obs.is_some_and(|n| n.len() == rows * config.obs_dim))
    }
}

/// Owned samples that passed the check: what a server moves to the thread that
/// trains, so the batch is not checked again there.
#[derive(Clone, Debug)]
pub struct CheckedSamples(Samples);

impl CheckedSamples {
    pub fn batch(&self) -> Checked<'_> {
        Checked(self.0.as_batch())
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

impl Samples {
    /// [`Batch::check`] for owned samples.
    ///
    /// # Errors
    /// As [`Batch::check`].
    pub fn check(self, config: &CriticConfig) -> Result<CheckedSamples, InvalidArgument> {
        self.as_batch().check(config)?;
        Ok(CheckedSamples(self))
    }
}

fn check_shape(field: &str, data: &[f32], rows: usize, width: usize) -> Result<(), InvalidArgument> {
    if data.len() != rows * width {
        return Err(invalid(
            field,
            format!("expected {rows} x {width} = {} values (one row per reward), got {}", rows * width, data.len()),
        ));
    }
    Ok(())
}

fn check_finite(field: &str, data: &[f32], width: usize) -> Result<(), InvalidArgument> {
    match data.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => {
            let what = if data[i].is_nan() { "NaN" } else { "Inf" };
            Err(invalid(field, format!("{what} at sample {}, element {} (flat index {i})", i / width.max(1), i % width.max(1))))
        }
    }
}
