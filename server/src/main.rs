//! `reward-critic-server`: placeholder until the gRPC service lands (issue 3).
//! It already accepts the contract's main flags so scripts can be written against it.

use clap::Parser;

#[derive(Parser, Debug)]
#[command(version, about = "reward-correction service (gRPC): distributional reward critics")]
struct Args {
    /// Address of the gRPC listener.
    #[arg(long, env = "REWARD_CRITIC_LISTEN", default_value = "127.0.0.1:50051")]
    listen: String,
    /// Embedded session store.
    #[arg(long, env = "REWARD_CRITIC_DATA_DIR", default_value = "./reward-critic-data")]
    data_dir: std::path::PathBuf,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    eprintln!(
        "reward-critic-server {}: the gRPC service is not built yet (would listen on {}, data in {}); \
         the critic core is available as the `reward_critic` library.",
        env!("CARGO_PKG_VERSION"),
        args.listen,
        args.data_dir.display()
    );
    std::process::ExitCode::from(2)
}
