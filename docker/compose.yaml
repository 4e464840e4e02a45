# The server with its data in a named volume:      docker compose -f docker/compose.yaml up
# With Grafana on http://127.0.0.1:3000 as well:    docker compose -f docker/compose.yaml --profile grafana up
name: swarmtopo

services:
  swarmtopo:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: swarmtopo:latest
    environment:
      SWARMTOPO_LISTEN: 0.0.0.0:8080
      SWARMTOPO_DATA_DIR: /data
      SWARMTOPO_LOG: info
      SWARMTOPO_SHUTDOWN_GRACE_SECS: "30"
      # Uncomment to require bearer tokens (then give Grafana the read token too):
      # SWARMTOPO_WRITE_TOKEN: change-me
      # SWARMTOPO_READ_TOKEN: change-me-too
    ports:
      - "8080:8080"
    volumes:
      - swarmtopo-data:/data
    restart: unless-stopped
    # Longer than SWARMTOPO_SHUTDOWN_GRACE_SECS, so running jobs reach a safe point on stop.
    stop_grace_period: 40s

  grafana:
    image: grafana/grafana-oss:11.4.0
    profiles: ["grafana"]
    environment:
      GF_INSTALL_PLUGINS: yesoreyeram-infinity-datasource
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
    ports:
      - "3000:3000"
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    depends_on:
      - swarmtopo

volumes:
  swarmtopo-data:
