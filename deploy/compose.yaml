# The concerto farm: one learner, one experiment, N simulated benches (workers; 3 by default), Prometheus, and
# Grafana under the `grafana` profile. Images come from deploy/build-images.sh (no registry is needed);
# Grafana's image must be loaded by hand (`docker load`, see docs/deploy.md).
#
#   deploy/build-images.sh
#   docker-compose -f deploy/compose.yaml up -d                      # or `docker compose`
#   docker-compose -f deploy/compose.yaml up -d --scale worker=8     # grow (or shrink) the farm
#   docker-compose -f deploy/compose.yaml --profile grafana up -d    # with Grafana
#
# Published on 127.0.0.1 only: learner gRPC ${LEARNER_PORT:-50051}, Prometheus ${PROMETHEUS_PORT:-9090},
# Grafana ${GRAFANA_PORT:-3000}.

services:
  learner:
    image: ${CONCERTO_IMAGE:-concerto:latest}
    command: ["learner", "--listen", "0.0.0.0:50051", "--data", "/data", "--metrics", "0.0.0.0:9100"]
    environment:
      CONCERTO_LOG: info
    volumes:
      - learner-data:/data
    ports:
      - "127.0.0.1:${LEARNER_PORT:-50051}:50051"
    # SIGTERM writes a final checkpoint of every experiment (replay included) before exiting.
    stop_grace_period: 2m
    restart: unless-stopped
    # No healthcheck: the image has no shell or probe program. Clients retry instead (the
    # experiment service below by its restart policy, the workers by backoff and restart).

  # One-shot: create the experiments of the farm file deploy/farms/${FARM}.toml (`endless`: one
  # experiment `farm` without an end; `table3`: the paper's Table 3, 12 experiments of 450,000 env
  # steps; `smoke`: the same shape, short). Applying the same file again is a no-op, so a re-run
  # (or a restart of the farm) is safe. It exits non-zero while the learner is not up yet;
  # on-failure restarts it until it succeeds.
  experiment:
    image: ${CONCERTO_IMAGE:-concerto:latest}
    command: ["experiment", "apply", "--learner", "http://learner:50051", "/farms/${FARM:-endless}.toml"]
    volumes:
      - ./farms:/farms:ro
    depends_on: [learner]
    restart: on-failure

  # The simulated benches: one service, as many replicas as wanted (`up -d --scale worker=N`, or
  # WORKERS=N). Each asks the learner for the experiment that most needs a worker (`--farm`),
  # moves on when it finishes and exits 0 when the farm is done. Each registers under its
  # container's host name, which differs per replica, and the learner gives every name its own
  # worker id (kept in the experiment's workers.json): a replica that is restarted resumes its
  # sequence; two processes can never share an id unseen.
  worker:
    image: ${CONCERTO_IMAGE:-concerto:latest}
    command: ["worker", "--learner", "http://learner:50051", "--farm",
              "--status-file", "/data/status.json"]
    scale: ${WORKERS:-3}
    depends_on: [learner]
    environment:
      CONCERTO_LOG: info
    # A worker exits when the experiment does not exist yet (NOT_FOUND) or when the learner stays
    # unreachable through its reconnect backoff; the restart brings it back. It reconnects by
    # itself while it runs.
    restart: on-failure

  prometheus:
    image: ${PROMETHEUS_IMAGE:-concerto-prometheus:latest}
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:${PROMETHEUS_PORT:-9090}:9090"
    depends_on: [learner]
    restart: unless-stopped

  grafana:
    profiles: ["grafana"]
    image: ${GRAFANA_IMAGE:-grafana/grafana-oss:latest}
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/concerto/concerto.json
    volumes:
      - ./grafana/provisioning/datasources:/etc/grafana/provisioning/datasources:ro
      - ./grafana/provisioning/dashboards:/etc/grafana/provisioning/dashboards:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards/concerto:ro
    ports:
      - "127.0.0.1:${GRAFANA_PORT:-3000}:3000"
    depends_on: [prometheus]
    restart: unless-stopped

volumes:
  learner-data:
  prometheus-data:
