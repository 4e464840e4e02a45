# swarmtopo serve in a container. Build from the repository root:
#   docker build -f docker/Dockerfile -t swarmtopo .
# Run (REST and gRPC share the one port):
#   docker run -p 8080:8080 -v swarmtopo-data:/data swarmtopo
# Configuration is by environment variables only: every SWARMTOPO_* of `swarmtopo serve --help`.

FROM rust:1-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin swarmtopo

FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends curl ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --user-group --home-dir /data --no-create-home swarmtopo \
    && mkdir /data \
    && chown swarmtopo:swarmtopo /data
COPY --from=build /src/target/release/swarmtopo /usr/local/bin/swarmtopo
ENV SWARMTOPO_LISTEN=0.0.0.0:8080 \
    SWARMTOPO_DATA_DIR=/data \
    SWARMTOPO_LOG=info
VOLUME /data
EXPOSE 8080
USER swarmtopo
HEALTHCHECK --interval=10s --timeout=3s --start-period=10s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
ENTRYPOINT ["swarmtopo"]
CMD ["serve"]
