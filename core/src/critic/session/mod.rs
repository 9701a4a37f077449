//! What a session adds around a critic: checked batches ([`batch`]), streaming
//! rounds over a replay window ([`rounds`]) and the per-round record ([`history`]).

pub mod batch;
pub mod history;
pub mod rounds;
