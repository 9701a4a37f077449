//! The correction methods: the classifier that DRC and GDRC train ([`classifier`],
//! its decoders in [`posterior`]), GDRC's lattice ([`gdrc`], [`lattice`]) and its
//! candidate selection ([`select`]), SR's confusion matrices ([`confusion`]), RE's
//! regression ([`regression`]), and what they share: bins ([`labels`]), the
//! reward range ([`range`]) and a linear solver ([`linalg`]); and the user's trusted
//! rewards ([`anchors`]).

pub mod anchors;
pub mod classifier;
pub mod confusion;
pub mod gdrc;
pub mod labels;
pub mod lattice;
mod linalg;
pub mod posterior;
pub mod range;
pub mod regression;
pub mod select;
