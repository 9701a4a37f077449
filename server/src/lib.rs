//! reward-critic-server: the gRPC service around the critic core (the
//! `reward-critic` crate): sessions, persistence, auth,
//! limits, health, reflection and metrics. The layout follows tokio's
//! mini-redis: [`server::run`] serves a bound listener until a shutdown signal;
//! the binary only parses flags, sets up logging, binds and calls it.
//!
//! - [`convert`]: wire messages <-> core types (arrays, configs, stats).
//! - [`registry`]: the stored sessions: admission, where corrections run, how
//!   rounds commit, and which sessions stay in memory (idle unload, ttl).
//! - [`store`]: the embedded session store (atomic files in `--data-dir`).
//! - [`auth`]: bearer tokens and session ownership.
//! - [`heap`]: returning freed session memory to the OS.
//! - [`idle`]: closing connections that stay without a call.
//! - [`handlers`]: the `RewardCritic` methods.
//! - [`web`]: the HTTP listener: `/metrics` and the live session page.
//! - [`server`]: wiring, TLS, health, graceful shutdown.

pub mod auth;
pub mod convert;
pub mod handlers;
pub mod heap;
pub mod idle;
pub mod registry;
pub mod server;
pub mod store;
pub mod web;

/// Generated protobuf and gRPC code for `reward_critic.v1` (the `reward-critic-proto` crate).
pub use reward_critic_proto::v1 as pb;

/// Names of the Prometheus metrics.
pub mod metric {
    /// Requests by `method` and gRPC `code`.
    pub const REQUESTS: &str = "reward_critic_requests_total";
    /// Rewards returned by Correct and CorrectStream.
    pub const SAMPLES_CORRECTED: &str = "reward_critic_samples_corrected_total";
    pub const ROUNDS: &str = "reward_critic_training_rounds_total";
    pub const ROUND_SECONDS: &str = "reward_critic_training_round_seconds";
    /// Stored sessions (loaded or not).
    pub const SESSIONS: &str = "reward_critic_sessions";
    /// Sessions in memory (the rest idled out: `--session-idle-unload`).
    pub const SESSIONS_LOADED: &str = "reward_critic_sessions_loaded";
    /// Idle sessions dropped from memory.
    pub const SESSION_UNLOADS: &str = "reward_critic_session_unloads_total";
    /// Unloaded sessions read back from their files by a call.
    pub const SESSION_RELOADS: &str = "reward_critic_session_reloads_total";
    /// Sessions deleted after their ttl without a call.
    pub const SESSION_EXPIRIES: &str = "reward_critic_session_expiries_total";
    pub const PERSIST_FAILURES: &str = "reward_critic_persist_failures_total";
    /// Calls refused RESOURCE_EXHAUSTED, by `limit` (the flag of the limit they were over).
    pub const LIMIT_REFUSALS: &str = "reward_critic_limit_refusals_total";
    /// Token-file rereads on SIGHUP, by `result` (`ok`, or `kept`: unusable, old tokens kept).
    pub const TOKEN_RELOADS: &str = "reward_critic_token_reloads_total";
}
