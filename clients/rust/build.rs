//! Generates the client stubs from the one `proto/` of the repository, with
//! protox (no protoc needed).

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto_dir = "../../proto";
    println!("cargo:rerun-if-changed={proto_dir}");
    let fds = protox::compile(["reward_critic/v1/reward_critic.proto"], [proto_dir])?;
    tonic_prost_build::configure().build_server(false).compile_fds(fds)?;
    Ok(())
}
