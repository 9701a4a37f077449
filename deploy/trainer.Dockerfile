# Example trainer: a cross-entropy-method agent on CartPole with flipped rewards, learning
# from the rewards the server corrects (deploy/examples/trainer.py). Build from the root:
#   docker build -f deploy/trainer.Dockerfile -t reward-critic-trainer .
# Without a registry: --build-arg RUST_IMAGE=localhost/rust:1.95-bookworm
#   --build-arg PYTHON_IMAGE=localhost/python:3.11-slim (deploy/base-images/build makes them).
ARG RUST_IMAGE=rust:1.95-bookworm
ARG PYTHON_IMAGE=python:3.11-slim

# Stage 1: the Python wheel (client + server binary). Its first lines are deploy/Dockerfile's,
# so after the server image is built this stage's cargo build is a cache hit.
FROM ${RUST_IMAGE} AS build
WORKDIR /src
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
RUN apt-get update && apt-get install -y --no-install-recommends python3-venv && rm -rf /var/lib/apt/lists/*
COPY clients/python clients/python
RUN python3 -m venv /opt/build && /opt/build/bin/pip wheel --no-cache-dir --no-deps -w /wheels ./clients/python

# Stage 2: Python with the wheel installed.
FROM ${PYTHON_IMAGE}
COPY --from=build /wheels /wheels
# [gym]: the trainer's perturbation wrapper needs gymnasium.
RUN pip install --no-cache-dir "$(ls /wheels/*.whl)[gym]" && rm -rf /wheels
WORKDIR /app
COPY deploy/examples/trainer.py /app/trainer.py
USER 10002
ENTRYPOINT ["python", "/app/trainer.py"]
