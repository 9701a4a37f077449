# A stand-in for python:3.11-slim (see ./build): Debian's python3 (3.11) in a venv on PATH,
# so `pip install` and `python` behave as in the official image.
FROM localhost/debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends python3-venv \
    && rm -rf /var/lib/apt/lists/* && python3 -m venv /usr/local/python
COPY ca.crt /etc/ssl/certs/ca-certificates.crt
ENV PATH=/usr/local/python/bin:$PATH PIP_CERT=/etc/ssl/certs/ca-certificates.crt
RUN python --version && pip --version
