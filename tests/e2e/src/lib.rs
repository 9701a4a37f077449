//! Harness for the end-to-end tests: starts the real `reward-critic-server`
//! binary on a free loopback port with its own data dir, and stops it.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use reward_critic_client::{Client, ConnectOptions};

/// The server binary: `REWARD_CRITIC_SERVER_BIN`, or the one cargo built
/// next to this test executable (`target/<profile>/reward-critic-server`).
pub fn server_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("REWARD_CRITIC_SERVER_BIN") {
        return p.into();
    }
    let exe = std::env::current_exe().expect("test executable path");
    let bin = exe.parent().and_then(Path::parent).expect("target/<profile>/deps").join("reward-critic-server");
    assert!(bin.exists(), "{} is missing: build it first (`cargo build --release -p reward-critic-server`)", bin.display());
    bin
}

pub struct Server {
    child: Option<Child>,
    /// `127.0.0.1:port`.
    pub addr: String,
    pub data_dir: PathBuf,
    args: Vec<String>,
}

impl Server {
    /// Starts a server on `data_dir` with extra flags, and waits until its
    /// health says SERVING (at most 30 s).
    pub fn start(data_dir: &Path, extra: &[&str]) -> Server {
        let args: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        let mut s = Server { child: None, addr: String::new(), data_dir: data_dir.to_path_buf(), args };
        s.spawn();
        s
    }

    fn spawn(&mut self) {
        let mut child = Command::new(server_bin())
            .args(["--listen", "127.0.0.1:0", "--data-dir"])
            .arg(&self.data_dir)
            .args(&self.args)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start reward-critic-server");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).expect("read the listening line");
        self.addr =
            line.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("unexpected first line {line:?}")).to_string();
        self.child = Some(child);
        self.wait_serving();
    }

    fn health(&self) -> bool {
        let mut cmd = Command::new(server_bin());
        cmd.args(["--health-check", "--listen", &self.addr]);
        for flag in ["--tls-cert", "--tls-key"] {
            if let Some(i) = self.args.iter().position(|a| a == flag) {
                cmd.args([flag, &self.args[i + 1]]);
            }
        }
        cmd.stdout(Stdio::null()).status().is_ok_and(|s| s.success())
    }

    /// Whether the health check reports SERVING now.
    pub fn is_serving(&self) -> bool {
        self.health()
    }

    fn wait_serving(&self) {
        let start = Instant::now();
        while !self.health() {
            assert!(start.elapsed() < Duration::from_secs(30), "server on {} never became SERVING", self.addr);
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The server's process id.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("running").id()
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// A client without a token.
    pub async fn client(&self) -> Client {
        self.client_with(ConnectOptions::default()).await
    }

    pub async fn client_with(&self, options: ConnectOptions) -> Client {
        Client::connect(&self.url(), options).await.expect("connect")
    }

    /// SIGKILL: no chance to store anything.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// SIGTERM, then wait (at most `within`) for the exit status.
    pub fn terminate(&mut self, within: Duration) -> ExitStatus {
        let mut child = self.child.take().expect("running");
        Command::new("kill").args(["-TERM", &child.id().to_string()]).status().expect("kill -TERM");
        let start = Instant::now();
        loop {
            if let Some(status) = child.try_wait().expect("wait") {
                return status;
            }
            if start.elapsed() > within {
                let _ = child.kill();
                panic!("server did not exit within {within:?} of SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Starts the same server again (same data dir and flags, new port).
    pub fn restart(&mut self) {
        self.kill();
        self.spawn();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The README's Rust examples, compiled (and, where not `no_run`, run) as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../../../README.md")]
pub struct ReadmeDoctests;

/// The Rust client guide's examples, as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../../../docs/rust.md")]
pub struct RustGuideDoctests;
