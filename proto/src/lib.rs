//! The wire types of the reward-critic service, generated from
//! `proto/reward_critic/v1/reward_critic.proto`: one set of messages shared by the
//! server (`reward-critic-server`) and the client (`reward-critic-client`), with
//! the client stub (`v1::reward_critic_client`) and the server trait
//! (`v1::reward_critic_server`).

/// `reward_critic.v1`: messages and gRPC stubs.
pub mod v1 {
    tonic::include_proto!("reward_critic.v1");
    /// Encoded descriptors, for a reflection service.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("reward_critic_descriptor");
}
