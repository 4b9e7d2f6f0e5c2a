# Grafana dashboard provisioning: loads deploy/grafana/dashboards/*.json (mounted at
# /var/lib/grafana/dashboards/concerto by deploy/compose.yaml).
apiVersion: 1
providers:
  - name: concerto
    folder: concerto
    type: file
    disableDeletion: true
    allowUiUpdates: false
    updateIntervalSeconds: 30
    options:
      path: /var/lib/grafana/dashboards/concerto
      foldersFromFilesStructure: false
