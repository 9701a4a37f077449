//! The correction methods: the classifier that DRC and GDRC train ([`classifier`],
//! its decoders in [`posterior`]), GDRC's lattice ([`gdrc`], [`lattice`]) and its
//! candidate selection ([`select`]), SR's confusion matrices ([`confusion`]), RE's
//! regression ([`regression`]), and what they share: bins ([`labels`]) and the
//! reward range ([`range`]).

pub mod classifier;
pub mod confusion;
pub mod gdrc;
pub mod labels;
pub mod lattice;
pub mod posterior;
pub mod range;
pub mod regression;
pub mod select;
