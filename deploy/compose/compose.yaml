# A coordinator and workers on one Docker host (or a swarm):
#   head -c 32 /dev/urandom | base64 > deploy/compose/token
#   docker compose -f deploy/compose/compose.yaml build        # the image vcp:0.1.0
#   docker compose -f deploy/compose/compose.yaml up -d --scale worker=4
#   VCP_TOKEN_FILE=deploy/compose/token vcp submit examples/gridworld-q-learning.toml --watch
# The coordinator's port is published on the host's loopback only; put TLS in front (or give
# the coordinator --tls-cert/--tls-key) before publishing it further.
name: vcp

x-image: &image
  image: vcp:0.1.0
  pull_policy: never               # built here (the coordinator's `build`), never pulled

secrets:
  vcp-token:
    file: ./token

volumes:
  vcp-data: {}

services:
  coordinator:
    <<: *image
    build:
      context: ../..
      dockerfile: deploy/Dockerfile
    command: ["coordinator", "--listen", "0.0.0.0:7878", "--data-dir", "/var/lib/vcp/data",
              "--token-file", "/run/secrets/vcp-token"]
    environment:
      RUST_LOG: info
    secrets: [vcp-token]
    volumes:
      # The image creates /var/lib/vcp/data owned by vcp: the new volume takes that owner.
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
    <<: *image
    # Each replica serves its cached pieces to the others on 7879, so a learning set is fetched
    # from the coordinator about once, not once per worker. Listening on every interface with
    # no --advertise, a worker advertises its own address towards the coordinator: here its
    # address on the compose network, which differs per replica (no shell or tool needed).
    command: ["worker", "--coordinator", "http://coordinator:7878",
              "--token-file", "/run/secrets/vcp-token",
              "--listen", "0.0.0.0:7879", "--cache-dir", "/var/lib/vcp/cache"]
    environment:
      RUST_LOG: info
    secrets: [vcp-token]
    depends_on:
      coordinator: {condition: service_healthy}
    restart: unless-stopped          # workers are stateless; they reconnect with backoff
    stop_grace_period: 5m            # SIGTERM: finish and report the running tasks
