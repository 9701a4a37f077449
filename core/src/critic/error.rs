//! Errors of the critic core. Every rejection names the field at fault, so the
//! service can hand it to the caller unchanged (as gRPC INVALID_ARGUMENT).

/// A config or batch that cannot be used. Nothing was changed by the call.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct InvalidArgument {
    /// The field at fault, e.g. `n_bins`, `confusion_matrix[2]`, `obs`.
    pub field: String,
    pub reason: String,
}

impl InvalidArgument {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        InvalidArgument { field: field.into(), reason: reason.into() }
    }
}

/// A saved state that cannot be restored.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    #[error("not a reward-critic state: {0}")]
    Format(String),
    #[error("unsupported state version {0}")]
    Version(u32),
    #[error("state holds an invalid config: {0}")]
    Config(#[from] InvalidArgument),
}

pub(crate) fn invalid(field: impl Into<String>, reason: impl Into<String>) -> InvalidArgument {
    InvalidArgument::new(field, reason)
}
