//! Conversions between wire messages and the critic core. Every rejection is
//! an `InvalidArgument` naming the field.

use crate::pb;
use reward_critic::critic::{
    BinValue, BinsKind, CriticConfig, DecodingKind, Feature, FlatConfig, InvalidArgument, Loss, MatrixDecoder, Method,
    RangeEstimate, Regime, RoundRecord, Samples, Selector, SelfCheck, Stats,
};

fn invalid(field: &str, reason: impl Into<String>) -> InvalidArgument {
    InvalidArgument::new(field, reason)
}

/// Decodes a tensor that must have shape `[rows]` (`width == None`) or `[rows, width]`.
/// A missing tensor is an empty one (valid only for zero-width inputs).
pub fn tensor(field: &str, t: Option<&pb::Tensor>, rows: usize, width: Option<usize>) -> Result<Vec<f32>, InvalidArgument> {
    let expected: Vec<u64> = match width {
        None => vec![rows as u64],
        Some(w) => vec![rows as u64, w as u64],
    };
    // Checked: a shape like [2^62] must not wrap to an empty tensor.
    let count = expected
        .iter()
        .try_fold(1u64, |a, &b| a.checked_mul(b))
        .filter(|c| c.checked_mul(4).is_some_and(|bytes| usize::try_from(bytes).is_ok()))
        .ok_or_else(|| invalid(field, format!("shape {expected:?} is too large")))? as usize;
    let Some(t) = t else {
        if count == 0 {
            return Ok(Vec::new());
        }
        return Err(invalid(field, format!("missing; expected shape {expected:?}")));
    };
    if t.shape != expected {
        return Err(invalid(field, format!("shape {:?}, expected {expected:?} (one row per reward)", t.shape)));
    }
    if t.data.len() != 4 * count {
        return Err(invalid(field, format!("{} data bytes, expected {} (float32 x {count})", t.data.len(), 4 * count)));
    }
    Ok(t.to_f32())
}

/// Rows of a batch: the length of its rewards.
pub fn batch_rows(rewards: Option<&pb::Tensor>) -> Result<usize, InvalidArgument> {
    let t = rewards.ok_or_else(|| invalid("rewards", "missing"))?;
    match t.shape.as_slice() {
        [0] => Err(invalid("rewards", "empty batch")),
        [n] => Ok(*n as usize),
        other => Err(invalid("rewards", format!("shape {other:?}, expected [B]"))),
    }
}

/// A Correct request's arrays decoded per the wire shapes the session's config
/// gives (`rows` from the rewards). The samples' own check (finite values, the
/// features' needs) is the core's [`Samples::check`], run once by the registry.
/// `terminated`/`truncated` are not used by the critics; a length that does
/// not match is still refused.
///
/// # Errors
/// A tensor of the wrong shape or size, or flags of the wrong length.
pub fn samples_from_pb(req: &pb::CorrectRequest, rows: usize, c: &CriticConfig) -> Result<Samples, InvalidArgument> {
    // Observations of the right width but another count of rows: the rewards are what
    // does not match (a batch has one reward per row), not the observations.
    if let Some(obs) = req.obs.as_ref() {
        if obs.shape.len() == 2 && obs.shape[1] == c.obs_dim as u64 && obs.shape[0] != rows as u64 {
            return Err(invalid("rewards", format!("{rows} rewards for {} rows of obs (one reward per row)", obs.shape[0])));
        }
    }
    let samples = Samples {
        rewards: tensor("rewards", req.rewards.as_ref(), rows, None)?,
        obs: tensor("obs", req.obs.as_ref(), rows, Some(c.obs_dim))?,
        actions: tensor("actions", req.actions.as_ref(), rows, Some(c.act_dim))?,
        next_obs: req.next_obs.as_ref().map(|t| tensor("next_obs", Some(t), rows, Some(c.obs_dim))).transpose()?,
        // Its length is the core's check of the samples (`Batch::check`), as the values' are.
        trusted: req.trusted.clone(),
    };
    for (field, v) in [("terminated", &req.terminated), ("truncated", &req.truncated)] {
        if !v.is_empty() && v.len() != rows {
            return Err(invalid(field, format!("{} flags for {rows} samples", v.len())));
        }
    }
    Ok(samples)
}

pub fn to_tensor(values: &[f32]) -> pb::Tensor {
    pb::Tensor::from_f32(values, vec![values.len() as u64])
}

fn parse_feature(s: &str) -> Result<Feature, InvalidArgument> {
    Ok(match s {
        "obs" => Feature::Obs,
        "action" => Feature::Action,
        "next_obs" => Feature::NextObs,
        other => return Err(invalid("features", format!("unknown feature {other:?}; expected obs, action or next_obs"))),
    })
}

fn feature_name(f: Feature) -> &'static str {
    match f {
        Feature::Obs => "obs",
        Feature::Action => "action",
        Feature::NextObs => "next_obs",
    }
}

/// A wire config to a core config, checked as a whole.
pub fn config_from_pb(c: &pb::SessionConfig) -> Result<CriticConfig, InvalidArgument> {
    flat_config_from_pb(c)?.try_into()
}

/// A closed set's proto enum: its value names are `PREFIX` plus the string in capitals.
trait ClosedSet {
    const PREFIX: &'static str;
    /// The proto name of wire value `value` (`None`: no value of the enum).
    fn name_of(value: i32) -> Option<&'static str>;
    /// The wire value of proto name `name`.
    fn value_of(name: &str) -> Option<i32>;
}

macro_rules! closed_sets {
    ($($set:ident: $prefix:literal),* $(,)?) => {$(
        impl ClosedSet for pb::$set {
            const PREFIX: &'static str = $prefix;
            fn name_of(value: i32) -> Option<&'static str> {
                pb::$set::try_from(value).ok().map(|e| e.as_str_name())
            }
            fn value_of(name: &str) -> Option<i32> {
                pb::$set::from_str_name(name).map(|e| e as i32)
            }
        }
    )*};
}

closed_sets!(Method: "METHOD_", Loss: "LOSS_", Selector: "SELECTOR_", Bins: "BINS_", Decoder: "DECODER_");

/// A closed set's value, from its string (`field`) or the enum `E` beside it
/// (`{field}_enum`, wire value `value`): either may be unset, and set together they
/// must agree.
fn closed_set<E: ClosedSet>(field: &str, string: &str, value: i32) -> Result<String, InvalidArgument> {
    let Some(name) = E::name_of(value) else {
        return Err(invalid(&format!("{field}_enum"), format!("unknown value {value}")));
    };
    let from_enum = name.strip_prefix(E::PREFIX).unwrap_or(name).to_ascii_lowercase();
    match (string, from_enum.as_str()) {
        (string, "unspecified") => Ok(string.to_owned()),
        ("", from_enum) => Ok(from_enum.to_owned()),
        (string, from_enum) if string == from_enum => Ok(string.to_owned()),
        (string, _) => Err(invalid(field, format!("{string:?} disagrees with {field}_enum {name}"))),
    }
}

/// The enum value a closed set's string stands for (see [`closed_set`]); 0, the
/// enum's UNSPECIFIED, for an empty string (a setting that does not apply).
fn enum_value<E: ClosedSet>(string: &str) -> i32 {
    if string.is_empty() {
        return 0;
    }
    E::value_of(&format!("{}{}", E::PREFIX, string.to_ascii_uppercase())).unwrap_or(0)
}

/// The wire config's fields in the core's flat form (each field parsed, not yet
/// checked against the others).
fn flat_config_from_pb(c: &pb::SessionConfig) -> Result<FlatConfig, InvalidArgument> {
    let method = closed_set::<pb::Method>("method", &c.method, c.method_enum)?;
    let loss = closed_set::<pb::Loss>("loss", &c.loss, c.loss_enum)?;
    let selector = closed_set::<pb::Selector>("selector", &c.selector, c.selector_enum)?;
    let bins = closed_set::<pb::Bins>("bins", &c.bins, c.bins_enum)?;
    let decoder = closed_set::<pb::Decoder>("decoder", &c.decoder, c.decoder_enum)?;
    let method: Method = method.parse()?;
    let mut out = FlatConfig::new(method, c.obs_dim as usize, c.act_dim as usize);
    if !c.features.is_empty() {
        out.features = c.features.iter().map(|f| parse_feature(f)).collect::<Result<_, _>>()?;
    }
    out.n_bins = c.n_bins;
    out.reward_range = c.reward_range.as_ref().map(|r| (r.lo, r.hi));
    if !c.candidates.is_empty() {
        out.candidates = c.candidates.clone();
    }
    if !c.confusion_matrix.is_empty() {
        let n = c.n_bins.unwrap_or(0) as usize;
        if n > 0 && c.confusion_matrix.len() != n * n {
            return Err(invalid(
                "confusion_matrix",
                format!("{} values, expected n_bins x n_bins = {} (row-major)", c.confusion_matrix.len(), n * n),
            ));
        }
        // Without n_bins the matrix has no shape: pass it on as one row, so the core's
        // validation says what is wrong (n_bins missing, or no matrix for this method).
        let row = if n > 0 { n } else { c.confusion_matrix.len() };
        out.confusion_matrix = Some(c.confusion_matrix.chunks(row).map(<[f64]>::to_vec).collect());
    }
    if !c.hidden.is_empty() {
        out.hidden = Some(c.hidden.iter().map(|&h| h as usize).collect());
    }
    out.lr = c.lr;
    out.train_steps = c.train_steps;
    out.loss = match loss.as_str() {
        "" | "plain" => Loss::Plain,
        "ordinal" => Loss::Ordinal,
        other => return Err(invalid("loss", format!("unknown loss {other:?}; expected plain or ordinal"))),
    };
    out.selector = match selector.as_str() {
        "" | "paper" => Selector::Paper,
        "knee" => Selector::Knee,
        other => return Err(invalid("selector", format!("unknown selector {other:?}; expected paper or knee"))),
    };
    out.bins = match bins.as_str() {
        "" | "lattice" => BinsKind::Lattice,
        "candidates" => BinsKind::Candidates,
        other => return Err(invalid("bins", format!("unknown bins {other:?}; expected lattice or candidates"))),
    };
    out.range_estimate = match c.range_estimate.as_str() {
        "" | "percentile" => RangeEstimate::Percentile,
        "edge" => RangeEstimate::Edge,
        other => return Err(invalid("range_estimate", format!("unknown estimate {other:?}; expected percentile or edge"))),
    };
    if let Some(d) = c.vote_decay {
        out.vote_decay = d;
    }
    out.range_percentiles =
        (c.range_percentile_low.unwrap_or(out.range_percentiles.0), c.range_percentile_high.unwrap_or(out.range_percentiles.1));
    if let Some(w) = c.range_window {
        out.range_window = w as usize;
    }
    if let Some(h) = c.lattice_hold {
        out.lattice_hold = h;
    }
    if let Some(s) = c.sr_key_step {
        out.sr_key_step = s;
    }
    out.sr_bin_value = match c.sr_bin_value.as_str() {
        "" | "center" => BinValue::Center,
        "upper_edge" => BinValue::UpperEdge,
        other => return Err(invalid("sr_bin_value", format!("unknown value {other:?}; expected center or upper_edge"))),
    };
    out.margin = c.margin;
    let matrix_free = matches!(out.method, Method::Drc | Method::Gdrc) && out.confusion_matrix.is_none();
    match (decoder.as_str(), out.uses_decoder(), matrix_free) {
        ("", ..) => {}
        ("mixture", true, _) => out.decoder = MatrixDecoder::Mixture,
        ("likelihood", true, _) => out.decoder = MatrixDecoder::Likelihood,
        ("mode", _, true) => out.decoding = DecodingKind::Mode,
        ("posterior", _, true) => out.decoding = DecodingKind::Posterior,
        ("gated", _, true) => out.decoding = DecodingKind::Gated,
        ("mixture" | "likelihood", false, _) => {
            return Err(invalid("decoder", format!("{decoder:?} is for drc with a confusion_matrix")))
        }
        ("mode" | "posterior" | "gated", ..) => {
            return Err(invalid("decoder", format!("{decoder:?} is for drc without a confusion_matrix and gdrc")))
        }
        (other, ..) => {
            return Err(invalid(
                "decoder",
                format!("unknown value {other:?}; expected likelihood, mixture, mode, posterior or gated"),
            ))
        }
    }
    out.round_size = c.round_size.map(|v| v as usize);
    out.replay = c.replay.map(|v| v as usize);
    out.seed = c.seed;
    Ok(out)
}

/// The settings in effect, defaults filled in; each closed set as its string and its enum.
pub fn config_to_pb(config: &CriticConfig) -> pb::SessionConfig {
    let c = &FlatConfig::from(config);
    let mut out = pb::SessionConfig {
        method: c.method.name().into(),
        obs_dim: c.obs_dim as u32,
        act_dim: c.act_dim as u32,
        features: c.features.iter().map(|&f| feature_name(f).into()).collect(),
        n_bins: c.n_bins,
        reward_range: c.reward_range.map(|(lo, hi)| pb::Range { lo, hi }),
        candidates: if c.method == Method::Gdrc { c.candidates.clone() } else { Vec::new() },
        confusion_matrix: c.confusion_matrix.iter().flatten().flatten().copied().collect(),
        hidden: config.hidden_widths().iter().map(|&h| h as u32).collect(),
        lr: Some(config.learning_rate()),
        train_steps: Some(config.steps_per_round()),
        loss: match c.loss {
            Loss::Plain => "plain",
            Loss::Ordinal => "ordinal",
        }
        .into(),
        selector: match c.selector {
            Selector::Paper => "paper",
            Selector::Knee => "knee",
        }
        .into(),
        range_estimate: match c.range_estimate {
            RangeEstimate::Percentile => "percentile",
            RangeEstimate::Edge => "edge",
        }
        .into(),
        bins: if c.method == Method::Gdrc {
            match c.bins {
                BinsKind::Lattice => "lattice",
                BinsKind::Candidates => "candidates",
            }
        } else {
            ""
        }
        .into(),
        vote_decay: Some(c.vote_decay),
        range_percentile_low: Some(c.range_percentiles.0),
        range_percentile_high: Some(c.range_percentiles.1),
        range_window: Some(c.range_window as u64),
        lattice_hold: (c.method == Method::Gdrc && c.bins == BinsKind::Lattice).then_some(c.lattice_hold),
        sr_key_step: Some(c.sr_key_step),
        sr_bin_value: match c.sr_bin_value {
            BinValue::Center => "center",
            BinValue::UpperEdge => "upper_edge",
        }
        .into(),
        round_size: c.round_size.map(|v| v as u64),
        replay: c.replay.map(|v| v as u64),
        seed: c.seed,
        margin: c.margin,
        // Echoed only where it applies (drc with a matrix), as the config in effect.
        // (the mode stays unset, as before the posterior existed).
        decoder: match (c.uses_decoder(), c.decoder, c.decoding) {
            (true, MatrixDecoder::Likelihood, _) => "likelihood",
            (true, MatrixDecoder::Mixture, _) => "mixture",
            (false, _, DecodingKind::Posterior) => "posterior",
            (false, _, DecodingKind::Gated) => "gated",
            (false, _, DecodingKind::Mode) => "",
        }
        .into(),
        ..Default::default()
    };
    out.method_enum = enum_value::<pb::Method>(&out.method);
    out.loss_enum = enum_value::<pb::Loss>(&out.loss);
    out.selector_enum = enum_value::<pb::Selector>(&out.selector);
    out.bins_enum = enum_value::<pb::Bins>(&out.bins);
    out.decoder_enum = enum_value::<pb::Decoder>(&out.decoder);
    out
}

fn regime_name(r: Option<Regime>) -> String {
    match r {
        Some(Regime::Lattice) => "lattice",
        Some(Regime::NoLattice) => "no_lattice",
        Some(Regime::Held) => "held",
        None => "",
    }
    .into()
}

fn self_check_to_pb(c: &SelfCheck, bins: Option<u32>) -> pb::SelfCheck {
    pb::SelfCheck {
        agreement: c.agreement,
        base_rate: c.base_rate,
        samples: c.samples,
        held_out: c.held_out,
        noise: bins.map_or((1.0 - c.confident_agreement).min(c.floor_noise), |n| c.noise(n as usize)),
        floor_noise: c.floor_noise,
        confident_agreement: c.confident_agreement,
        temperature: c.temperature,
        break_even: c.break_even(bins.unwrap_or(2) as usize),
        pair_agreement: c.pair_agreement,
    }
}

pub fn record_to_pb(r: &RoundRecord) -> pb::RoundRecord {
    pb::RoundRecord {
        round: r.round,
        samples: r.samples,
        samples_seen: r.samples_seen,
        seconds: r.seconds,
        unix_time: r.unix_time,
        reward_range: r.reward_range.map(|(lo, hi)| pb::Range { lo, hi }),
        candidates: r.candidates.clone(),
        cross_entropy: r.cross_entropy.clone(),
        votes: r.votes.clone(),
        chosen_bins: r.chosen_bins,
        round_choice: r.round_choice,
        changed: r.changed,
        mean_abs_change: r.mean_abs_change,
        train_loss: r.train_loss,
        regime: regime_name(r.regime),
        lattice_spacing: r.lattice.map(|l| l.spacing),
        lattice_confidence: r.lattice.map(|l| l.confidence),
        self_check: r.self_check.map(|c| self_check_to_pb(&c, r.chosen_bins)),
        anchors: r.anchors,
        gated: r.gated,
    }
}

pub fn stats_to_pb(s: &Stats, pending: usize, buffer_bytes: usize, memory_bound: u64) -> pb::SessionStats {
    pb::SessionStats {
        samples_seen: s.samples_seen,
        rounds: s.rounds,
        reward_range: s.reward_range.map(|(lo, hi)| pb::Range { lo, hi }),
        candidates: s.candidates.clone(),
        chosen_bins: s.chosen_bins,
        round_choice: s.round_choice,
        votes: s.votes.clone(),
        cross_entropy: s.cross_entropy.clone(),
        train_loss: s.train_loss,
        memory_bytes: (s.memory_bytes + buffer_bytes) as u64,
        pending_samples: pending as u64,
        regime: regime_name(s.regime),
        lattice_spacing: s.lattice.map(|l| l.spacing),
        lattice_confidence: s.lattice.map(|l| l.confidence),
        self_check: s.self_check.map(|c| self_check_to_pb(&c, s.chosen_bins)),
        memory_bound_bytes: memory_bound,
        anchors: s.anchors,
        anchors_per_bin: s.anchor_rows.as_ref().map_or_else(Vec::new, |r| r.counts.clone()),
        anchor_matrix: s.anchor_rows.as_ref().map_or_else(Vec::new, |r| r.matrix.iter().flatten().copied().collect()),
        gated: s.gated,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_round_trips_with_defaults_filled() {
        let wire = pb::SessionConfig { method: "gdrc".into(), obs_dim: 3, act_dim: 2, ..Default::default() };
        let core = config_from_pb(&wire).unwrap();
        assert_eq!(core, CriticConfig::new(reward_critic::critic::MethodConfig::gdrc(), 3, 2));
        let echoed = config_to_pb(&core);
        // The lattice critic's own defaults (DRC and the paper's candidates: 256x256 at 1e-3).
        assert_eq!((echoed.hidden.clone(), echoed.lr), (vec![128, 128], Some(2e-3)));
        assert_eq!(echoed.candidates, (2..=18).step_by(2).collect::<Vec<u32>>());
        assert_eq!(
            config_from_pb(&echoed).unwrap(),
            CriticConfig { hidden: Some(vec![128, 128]), lr: Some(2e-3), train_steps: Some(40), ..core }
        );
        let drc = pb::SessionConfig {
            method: "drc".into(),
            n_bins: Some(4),
            reward_range: Some(pb::Range { lo: 0.0, hi: 1.0 }),
            ..wire
        };
        let echoed = config_to_pb(&config_from_pb(&drc).unwrap());
        assert_eq!((echoed.hidden, echoed.lr), (vec![256, 256], Some(1e-3)));
    }

    #[test]
    fn bad_fields_are_named() {
        let base = pb::SessionConfig {
            method: "sr_w".into(),
            obs_dim: 1,
            act_dim: 1,
            n_bins: Some(2),
            reward_range: Some(pb::Range { lo: 0.0, hi: 1.0 }),
            ..Default::default()
        };
        let e = config_from_pb(&pb::SessionConfig { confusion_matrix: vec![1.0; 3], ..base.clone() }).unwrap_err();
        assert_eq!(e.field, "confusion_matrix");
        let square = config_from_pb(&pb::SessionConfig { confusion_matrix: vec![0.9, 0.1, 0.2, 0.8], ..base.clone() }).unwrap();
        let reward_critic::critic::MethodConfig::SrW { confusion_matrix, .. } = square.method else { panic!("sr_w") };
        assert_eq!(confusion_matrix, vec![vec![0.9, 0.1], vec![0.2, 0.8]], "row-major, n_bins per row");
        let gdrc = pb::SessionConfig { method: "gdrc".into(), n_bins: None, confusion_matrix: vec![0.5; 4], ..base.clone() };
        let e = config_from_pb(&gdrc).unwrap_err();
        assert_eq!((e.field.as_str(), e.reason.as_str()), ("confusion_matrix", "only used by sr_w and drc"));
        assert_eq!(config_from_pb(&pb::SessionConfig { method: "magic".into(), ..base.clone() }).unwrap_err().field, "method");
        assert_eq!(
            config_from_pb(&pb::SessionConfig { features: vec!["reward".into()], ..base.clone() }).unwrap_err().field,
            "features"
        );
        assert_eq!(config_from_pb(&pb::SessionConfig { loss: "l2".into(), ..base }).unwrap_err().field, "loss");
    }

    #[test]
    fn closed_sets_come_as_strings_or_enums_and_must_agree() {
        let strings = pb::SessionConfig {
            method: "gdrc".into(),
            obs_dim: 3,
            act_dim: 2,
            loss: "ordinal".into(),
            selector: "knee".into(),
            bins: "candidates".into(),
            decoder: "gated".into(),
            ..Default::default()
        };
        let enums = pb::SessionConfig {
            method_enum: pb::Method::Gdrc as i32,
            obs_dim: 3,
            act_dim: 2,
            loss_enum: pb::Loss::Ordinal as i32,
            selector_enum: pb::Selector::Knee as i32,
            bins_enum: pb::Bins::Candidates as i32,
            decoder_enum: pb::Decoder::Gated as i32,
            ..Default::default()
        };
        let from_strings = config_from_pb(&strings).unwrap();
        assert_eq!(config_from_pb(&enums).unwrap(), from_strings);
        // Both set and agreeing is fine; the echo carries both, and reads back the same.
        let echoed = config_to_pb(&from_strings);
        assert_eq!((echoed.method.as_str(), echoed.method_enum), ("gdrc", pb::Method::Gdrc as i32));
        assert_eq!((echoed.decoder.as_str(), echoed.decoder_enum), ("gated", pb::Decoder::Gated as i32));
        let enums_of = |c: &pb::SessionConfig| (c.bins_enum, c.loss_enum, c.selector_enum);
        assert_eq!(enums_of(&echoed), (pb::Bins::Candidates as i32, pb::Loss::Ordinal as i32, pb::Selector::Knee as i32));
        assert_eq!(config_from_pb(&echoed).unwrap(), config_from_pb(&config_to_pb(&config_from_pb(&enums).unwrap())).unwrap());
        // A setting that does not apply is empty and UNSPECIFIED (drc has no bins search).
        let drc = pb::SessionConfig {
            method: "drc".into(),
            obs_dim: 3,
            act_dim: 2,
            n_bins: Some(4),
            reward_range: Some(pb::Range { lo: 0.0, hi: 1.0 }),
            ..Default::default()
        };
        let drc = config_to_pb(&config_from_pb(&drc).unwrap());
        assert_eq!((drc.method_enum, drc.bins.as_str(), drc.bins_enum), (pb::Method::Drc as i32, "", 0));
        // A disagreement names the string's field; a value the enum does not have names the enum's.
        let e = config_from_pb(&pb::SessionConfig { method_enum: pb::Method::Drc as i32, ..strings.clone() }).unwrap_err();
        assert_eq!(e.field, "method");
        assert!(e.reason.contains("METHOD_DRC"), "{}", e.reason);
        let e = config_from_pb(&pb::SessionConfig { loss_enum: 99, ..strings }).unwrap_err();
        assert_eq!(e.field, "loss_enum");
    }

    #[test]
    fn tensors_check_shape_and_bytes() {
        let t = pb::Tensor::from_f32(&[1.0, -2.5], vec![2, 1]);
        assert_eq!(tensor("obs", Some(&t), 2, Some(1)).unwrap(), vec![1.0, -2.5]);
        assert_eq!(tensor("obs", Some(&t), 3, Some(1)).unwrap_err().field, "obs");
        let short = pb::Tensor { shape: vec![2, 1], data: vec![0; 7] };
        assert!(tensor("obs", Some(&short), 2, Some(1)).unwrap_err().reason.contains("7 data bytes"));
        assert_eq!(tensor("next_obs", None, 2, Some(0)).unwrap(), Vec::<f32>::new());
        assert_eq!(tensor("obs", None, 2, Some(1)).unwrap_err().field, "obs");
        assert_eq!(batch_rows(Some(&pb::Tensor { shape: vec![0], data: vec![] })).unwrap_err().reason, "empty batch");
        // A huge shape with no data is too large, not empty: the size product must not wrap.
        let huge = pb::Tensor { shape: vec![1 << 62], data: vec![] };
        assert!(tensor("rewards", Some(&huge), 1 << 62, None).unwrap_err().reason.contains("too large"));
        assert!(tensor("obs", None, 1 << 62, Some(4)).unwrap_err().reason.contains("too large"));
    }
}
