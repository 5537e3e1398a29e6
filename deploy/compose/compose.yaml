# A coordinator and workers on one Docker host (or a swarm):
#   echo "$(head -c 32 /dev/urandom | base64)" > deploy/compose/token
#   docker build -f deploy/Dockerfile -t vcp .
#   docker compose -f deploy/compose/compose.yaml up -d --scale worker=4
#   VCP_TOKEN_FILE=deploy/compose/token vcp submit examples/gridworld-q-learning.toml --watch
# The coordinator's port is published on the host's loopback only; put TLS in front (or give
# the coordinator --tls-cert/--tls-key) before publishing it further.
name: vcp

secrets:
  vcp-token:
    file: ./token

volumes:
  vcp-data: {}

services:
  coordinator:
    image: vcp
    command: ["coordinator", "--listen", "0.0.0.0:7878", "--data-dir", "/var/lib/vcp/data",
              "--token-file", "/run/secrets/vcp-token"]
    environment:
      RUST_LOG: info
    secrets: [vcp-token]
    volumes:
      - vcp-data:/var/lib/vcp/data
    ports:
      - "127.0.0.1:7878:7878"
    restart: unless-stopped          # crash-only: a restart resumes every unfinished job
    healthcheck:
      test: ["CMD", "vcp", "workers", "--coordinator", "http://127.0.0.1:7878",
             "--token-file", "/run/secrets/vcp-token"]
      interval: 10s
      timeout: 5s
      retries: 3

  worker:
    image: vcp
    command: ["worker", "--coordinator", "http://coordinator:7878",
              "--token-file", "/run/secrets/vcp-token"]
    environment:
      RUST_LOG: info
    secrets: [vcp-token]
    depends_on: [coordinator]
    restart: unless-stopped          # workers are stateless; they reconnect with backoff
    stop_grace_period: 5m            # SIGTERM: finish and report the running tasks
