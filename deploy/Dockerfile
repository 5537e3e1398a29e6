# The `vcp` binary in a small image: build with the Rust toolchain, run on Debian slim.
#   docker build -f deploy/Dockerfile -t vcp:0.1.0 .      (from the repository's root)
# The tag is the crate version: Kubernetes and compose name it, so a rebuilt image is a new tag
# rather than a moving `latest`.
FROM rust:1.95-bookworm AS build
WORKDIR /src
# Dependencies first, in a layer of their own: it is rebuilt only when a manifest or the lock
# file changes, not on every edit of vcp's sources. Stub crates stand in for the sources; the
# wire contract (proto/) is copied whole, as its build script compiles vcp.proto.
COPY Cargo.toml Cargo.lock ./
COPY proto proto
COPY shared/Cargo.toml shared/
COPY worker/Cargo.toml worker/
COPY coordinator/Cargo.toml coordinator/
RUN mkdir -p shared/src worker/src coordinator/src \
 && touch shared/src/lib.rs worker/src/lib.rs \
 && echo 'fn main() {}' > coordinator/src/main.rs \
 && cargo build --release --locked -p vcp-coordinator \
 && rm -r shared/src worker/src coordinator/src
# Then vcp itself, with the bundled photographs and font it compiles in (assets/). The stubs'
# fingerprints are newer than the copied sources: touch the sources so cargo rebuilds the
# workspace's own crates (and only them).
COPY assets assets
COPY shared shared
COPY worker worker
COPY coordinator coordinator
RUN find shared worker coordinator -name '*.rs' -exec touch {} + \
 && cargo build --release --locked -p vcp-coordinator

FROM debian:bookworm-slim
# A pinned UID/GID: Kubernetes' runAsUser/fsGroup (deploy/kubernetes/vcp.yaml) and host
# bind mounts name it by number.
ARG VCP_UID=10001
RUN groupadd --system --gid "$VCP_UID" vcp \
 && useradd --system --uid "$VCP_UID" --gid vcp --home-dir /var/lib/vcp --create-home vcp \
 && mkdir -p /var/lib/vcp/data /var/lib/vcp/cache \
 && chown -R vcp:vcp /var/lib/vcp
# Created here, owned by vcp: a named volume mounted on a path the image has takes its owner.
VOLUME ["/var/lib/vcp/data"]
COPY --from=build /src/target/release/vcp /usr/local/bin/vcp
USER vcp:vcp
WORKDIR /var/lib/vcp
# 7878: the coordinator; 7879: a worker's piece service (--listen), for its peers.
EXPOSE 7878 7879
ENTRYPOINT ["/usr/local/bin/vcp"]
