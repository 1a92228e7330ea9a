# Grafana data source for deploy/compose.yaml (the dashboard refers to it by uid).
apiVersion: 1
datasources:
  - name: Prometheus
    uid: loopd-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false
