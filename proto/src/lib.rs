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

#[cfg(not(target_endian = "little"))]
compile_error!("tensors are little-endian float32 on the wire, converted by a plain cast: little-endian targets only");

impl v1::Tensor {
    /// A float32 tensor of `shape` (row-major, little-endian as the wire wants).
    pub fn from_f32(values: &[f32], shape: Vec<u64>) -> Self {
        v1::Tensor { shape, data: bytemuck::cast_slice(values).to_vec() }
    }

    /// The data as float32 values; a trailing partial value is dropped (check
    /// `data.len()` against the shape first).
    pub fn to_f32(&self) -> Vec<f32> {
        let whole = self.data.len() / 4 * 4;
        // pod_collect_to_vec copies, so the message buffer's alignment does not matter.
        bytemuck::pod_collect_to_vec(&self.data[..whole])
    }
}

#[cfg(test)]
mod tests {
    use super::v1::Tensor;

    #[test]
    fn float32_round_trip_is_little_endian() {
        let t = Tensor::from_f32(&[1.0, -2.5], vec![2]);
        assert_eq!(t.data[..4], 1.0f32.to_le_bytes());
        assert_eq!(t.data[4..], (-2.5f32).to_le_bytes());
        assert_eq!(t.to_f32(), vec![1.0, -2.5]);
        let odd = Tensor { shape: vec![1], data: vec![0, 0, 128, 63, 7] };
        assert_eq!(odd.to_f32(), vec![1.0]);
    }
}
