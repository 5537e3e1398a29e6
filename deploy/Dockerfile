# The `vcp` binary in a small image: build with the Rust toolchain, run on Debian slim.
#   docker build -f deploy/Dockerfile -t vcp .
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p vcp-coordinator

FROM debian:bookworm-slim
RUN useradd --system --home /var/lib/vcp --create-home vcp
COPY --from=build /src/target/release/vcp /usr/local/bin/vcp
USER vcp
EXPOSE 7878
ENTRYPOINT ["/usr/local/bin/vcp"]
