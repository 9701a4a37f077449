# docker compose -f deploy/compose.yaml up --build     (or podman-compose; deploy/README.md)
# The server keeps sessions in a named volume; the token comes from a secret file
# (deploy/tokens.txt, one token per line; create it first, see deploy/README.md).
# Without a registry, name local base images: RUST_IMAGE, RUNTIME_IMAGE, PYTHON_IMAGE
# (deploy/base-images/build makes them). Host ports: RC_GRPC_PORT, RC_METRICS_PORT; token file: RC_TOKENS_FILE.
name: reward-critic
services:
  server:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
      args:
        RUST_IMAGE: ${RUST_IMAGE:-rust:1.95-bookworm}
        RUNTIME_IMAGE: ${RUNTIME_IMAGE:-debian:bookworm-slim}
    image: reward-critic:latest
    environment:
      REWARD_CRITIC_AUTH_TOKEN_FILE: /run/secrets/reward_critic_tokens
    secrets:
      - reward_critic_tokens
    volumes:
      - sessions:/data
    ports:
      - "${RC_GRPC_PORT:-50051}:50051"
      - "${RC_METRICS_PORT:-9090}:9090"
    stop_grace_period: 30s
    restart: unless-stopped
  trainer:
    build:
      context: ..
      dockerfile: deploy/trainer.Dockerfile
      args:
        RUST_IMAGE: ${RUST_IMAGE:-rust:1.95-bookworm}
        PYTHON_IMAGE: ${PYTHON_IMAGE:-python:3.11-slim}
    image: reward-critic-trainer:latest
    environment:
      REWARD_CRITIC_ADDRESS: server:50051
      REWARD_CRITIC_TOKEN_FILE: /run/secrets/reward_critic_tokens
      ITERATIONS: "12"
    secrets:
      - reward_critic_tokens
    depends_on:
      server:
        condition: service_healthy
volumes:
  sessions: {}
secrets:
  reward_critic_tokens:
    file: ${RC_TOKENS_FILE:-./tokens.txt}
