# A stand-in for rust:1.95-bookworm (see ./build): Debian, a C toolchain for the linker
# and the host's Rust toolchain, laid out like the official
# image (cargo and rustc on PATH, CARGO_HOME /usr/local/cargo).
FROM localhost/debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*
COPY toolchain /usr/local/rust
COPY ca.crt /etc/ssl/certs/ca-certificates.crt
ENV CARGO_HOME=/usr/local/cargo PATH=/usr/local/rust/bin:/usr/local/cargo/bin:$PATH
RUN cargo --version && rustc --version
