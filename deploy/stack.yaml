# The concerto farm as a Docker swarm stack: the same services as compose.yaml (learner, a one-shot
# `experiment apply` of deploy/farms/${FARM}.toml, workers, Prometheus) in swarm's terms.
#
#   deploy/build-images.sh
#   docker swarm init --advertise-addr 127.0.0.1          # once, if this node is not in a swarm
#   docker stack deploy -c deploy/stack.yaml --resolve-image never concerto
#   docker service scale concerto_worker=8
#   docker stack rm concerto                               # the learner's volume stays: a new deploy resumes
#
# Every service uses `endpoint_mode: dnsrr` (the service name resolves to its tasks' addresses; no
# virtual IP, which does not answer on every host) and publishes its ports in `host` mode. The
# images are the local ones (`--resolve-image never`: there is no registry). Tested by tests/swarm.sh.
version: "3.8"

services:
  learner:
    image: ${CONCERTO_IMAGE:-concerto:latest}
    command: ["learner", "--listen", "0.0.0.0:50051", "--data", "/data", "--metrics", "0.0.0.0:9100"]
    environment:
      CONCERTO_LOG: info
    volumes:
      - learner-data:/data
    ports:
      - target: 50051
        published: ${LEARNER_PORT:-50051}
        protocol: tcp
        mode: host
    # SIGTERM writes a final checkpoint of every experiment (replay included) before exiting.
    stop_grace_period: 2m
    deploy:
      endpoint_mode: dnsrr
      replicas: 1
      restart_policy:
        condition: any

  # One-shot: apply the farm file (the same file again is a no-op); retried until the learner answers.
  experiment:
    image: ${CONCERTO_IMAGE:-concerto:latest}
    command: ["experiment", "apply", "--learner", "http://learner:50051", "/farm.toml"]
    configs:
      - source: farm
        target: /farm.toml
    deploy:
      endpoint_mode: dnsrr
      restart_policy:
        condition: on-failure
        delay: 2s

  # Farm workers: each asks for the experiment that most needs one and registers under its host
  # name, one per replica slot (worker-1, worker-2, ...), so `docker service scale concerto_worker=N`
  # is all it takes, and after a redeploy each slot gets its worker id back and resumes its sequence.
  worker:
    image: ${CONCERTO_IMAGE:-concerto:latest}
    hostname: "{{.Service.Name}}-{{.Task.Slot}}"
    command: ["worker", "--learner", "http://learner:50051", "--farm", "--status-file", "/data/status.json"]
    environment:
      CONCERTO_LOG: info
    deploy:
      endpoint_mode: dnsrr
      replicas: ${WORKERS:-1}
      restart_policy:
        condition: on-failure
        delay: 2s

  prometheus:
    image: ${PROMETHEUS_IMAGE:-concerto-prometheus:latest}
    configs:
      - source: prometheus
        target: /etc/prometheus/prometheus.yml
    volumes:
      - prometheus-data:/prometheus
    ports:
      - target: 9090
        published: ${PROMETHEUS_PORT:-9090}
        protocol: tcp
        mode: host
    deploy:
      endpoint_mode: dnsrr
      restart_policy:
        condition: any

volumes:
  learner-data:
  prometheus-data:

configs:
  farm:
    file: ./farms/${FARM:-endless}.toml
  prometheus:
    file: ./prometheus/prometheus.yml
