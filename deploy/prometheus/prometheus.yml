# Prometheus configuration of the compose farm: scrape the learner's metrics endpoint
# (`concerto learner --metrics 0.0.0.0:9100`, compose service `learner`).
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: concerto-learner
    static_configs:
      - targets: ["learner:9100"]
