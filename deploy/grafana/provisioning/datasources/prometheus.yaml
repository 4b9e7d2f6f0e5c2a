# Grafana datasource provisioning: the farm's Prometheus (compose service `prometheus`).
apiVersion: 1
datasources:
  - name: Prometheus
    uid: concerto-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false
    jsonData:
      timeInterval: 5s
