//! reward-critic: reward correction for reinforcement learning under corrupted
//! rewards, after the "distributional reward critic" paper (DRC and GDRC), with
//! the RE, SR_W and SR baselines. This crate is the algorithms alone: no
//! transport, no runtime. The gRPC service around it is `reward-critic-server`.
//!
//! # Layout
//! - [`critic`]: the algorithms. [`critic::Critic`] holds one session's critic:
//!   config and validation, labels, the classifier ensemble (DRC/GDRC), range
//!   estimate, selection and votes, baselines, and state save/load.
//! - [`nn`]: the MLP-ensemble engine the critics train with (hand-written
//!   forward/backward over `gemm`, and Adam).
//!
//! ```
//! use reward_critic::critic::{Batch, Critic, CriticConfig, Discretization, MethodConfig};
//!
//! // DRC on 4 bins over (0, 1); the settings of a method live in its variant.
//! let mut config = CriticConfig::new(MethodConfig::drc(Discretization::new(0.0, 1.0, 4)), 2, 1);
//! config.hidden = Some(vec![16, 16]);
//! let mut critic = Critic::new(config).unwrap();
//! let (obs, actions, rewards) = (vec![0.1f32; 8], vec![1.0f32; 4], vec![0.3f32; 4]);
//! let batch = Batch { obs: &obs, actions: &actions, rewards: &rewards, next_obs: None, trusted: None };
//! let out = critic.train_round(&batch).unwrap();
//! assert_eq!(out.rewards.len(), 4);
//! let bytes = critic.to_bytes();
//! let restored = Critic::from_bytes(&bytes).unwrap();
//! assert_eq!(restored.correct(&batch).unwrap(), critic.correct(&batch).unwrap());
//! ```

pub mod critic;
pub mod nn;
