# Loads the dashboards in /var/lib/grafana/dashboards (deploy/monitoring/grafana/dashboards).
apiVersion: 1
providers:
  - name: loopd
    folder: loopd
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards
