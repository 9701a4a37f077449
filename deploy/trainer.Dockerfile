# Example trainer: SB3 PPO on CartPole with flipped rewards, corrected by the server.
#   docker build -f deploy/trainer.Dockerfile -t reward-critic-trainer .
FROM python:3.11-slim
WORKDIR /app
COPY clients/python /src/clients/python
RUN pip install --no-cache-dir "/src/clients/python[sb3]"
COPY deploy/examples/trainer.py /app/trainer.py
USER 10002
ENTRYPOINT ["python", "/app/trainer.py"]
