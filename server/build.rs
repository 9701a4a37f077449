//! Generates the gRPC server code from `proto/` with protox (a pure-Rust proto
//! compiler: no protoc to install), and the descriptor set for reflection.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto_dir = "../proto";
    println!("cargo:rerun-if-changed={proto_dir}");
    let fds = protox::compile(["reward_critic/v1/reward_critic.proto"], [proto_dir])?;
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    // compile_fds does not write the descriptor set it is handed; reflection needs it.
    std::fs::write(out.join("reward_critic_descriptor.bin"), prost::Message::encode_to_vec(&fds))?;
    tonic_prost_build::configure().build_client(false).compile_fds(fds)?;
    Ok(())
}
