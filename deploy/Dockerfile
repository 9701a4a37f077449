# reward-critic-server image. Build from the repository root:
#   docker build -f deploy/Dockerfile -t reward-critic .
# Without a registry (podman here), make the base images first and name them:
#   deploy/base-images/build
#   podman build -f deploy/Dockerfile -t reward-critic \
#       --build-arg RUST_IMAGE=localhost/rust:1.95-bookworm --build-arg RUNTIME_IMAGE=localhost/debian:bookworm-slim .
# Stage 1 builds with the Rust toolchain image; stage 2 runs on slim Debian as a
# non-root user. The binary picks AVX-512/AVX2 kernels at run time, so the image
# runs on any x86-64 host.
ARG RUST_IMAGE=rust:1.95-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

FROM ${RUST_IMAGE} AS build
WORKDIR /src
# No debug info in the image's binary (the release profile keeps it for profiling).
# deploy/trainer.Dockerfile starts with the same lines, so its build reuses these layers.
ENV CARGO_PROFILE_RELEASE_DEBUG=0
COPY Cargo.toml Cargo.lock rustfmt.toml ./
# Every workspace member: cargo loads the whole workspace.
COPY core core
COPY proto proto
COPY server server
COPY clients/rust clients/rust
COPY synthetic synthetic
COPY tests/e2e tests/e2e
RUN cargo build --release --locked -p reward-critic-server --bin reward-critic-server

FROM ${RUNTIME_IMAGE}
RUN useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin reward-critic \
    && mkdir -p /data && chown reward-critic /data
COPY --from=build /src/target/release/reward-critic-server /usr/local/bin/reward-critic-server
# Every flag reads REWARD_CRITIC_<FLAG>; these are the container's defaults.
ENV REWARD_CRITIC_LISTEN=0.0.0.0:50051 \
    REWARD_CRITIC_DATA_DIR=/data \
    REWARD_CRITIC_METRICS_LISTEN=0.0.0.0:9090 \
    REWARD_CRITIC_LOG_FORMAT=json
VOLUME /data
EXPOSE 50051 9090
USER 10001
# gRPC health of the server itself (SERVING once stored sessions are loaded).
HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=3 \
    CMD ["reward-critic-server", "--health-check", "--listen", "127.0.0.1:50051"]
# docker stop sends SIGTERM: the server drains and stores every session.
STOPSIGNAL SIGTERM
ENTRYPOINT ["reward-critic-server"]
