# docker compose -f deploy/compose.yaml up --build
# The server keeps sessions in a named volume; the token comes from a secret file
# (deploy/tokens.txt, one token per line; create it first, see deploy/README.md).
name: reward-critic
services:
  server:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: reward-critic:latest
    environment:
      REWARD_CRITIC_AUTH_TOKEN_FILE: /run/secrets/reward_critic_tokens
    secrets:
      - reward_critic_tokens
    volumes:
      - sessions:/data
    ports:
      - "50051:50051"
      - "9090:9090"
    stop_grace_period: 30s
    restart: unless-stopped
  trainer:
    build:
      context: ..
      dockerfile: deploy/trainer.Dockerfile
    environment:
      REWARD_CRITIC_ADDRESS: server:50051
      REWARD_CRITIC_TOKEN_FILE: /run/secrets/reward_critic_tokens
      TIMESTEPS: "50000"
    secrets:
      - reward_critic_tokens
    depends_on:
      server:
        condition: service_healthy
volumes:
  sessions: {}
secrets:
  reward_critic_tokens:
    file: ./tokens.txt
