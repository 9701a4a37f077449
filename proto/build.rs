//! Generates the messages and both gRPC stubs from `reward_critic/v1/*.proto` with
//! protox (a pure-Rust proto compiler: no protoc to install), and the descriptor
//! set the server's reflection service serves.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=reward_critic");
    let fds = protox::compile(["reward_critic/v1/reward_critic.proto"], ["."])?;
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    // compile_fds does not write the descriptor set it is handed; reflection needs it.
    std::fs::write(out.join("reward_critic_descriptor.bin"), prost::Message::encode_to_vec(&fds))?;
    tonic_prost_build::configure().compile_fds(fds)?;
    Ok(())
}
