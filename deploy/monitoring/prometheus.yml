# Prometheus for deploy/compose.yaml: scrapes loopd's /metrics over TLS, trusting the
# certificate that loopd serves (tls/tls.crt, mounted as /etc/prometheus/loopd-ca.crt).
global:
  scrape_interval: 15s
  evaluation_interval: 15s

scrape_configs:
  - job_name: loopd
    scheme: https
    metrics_path: /metrics
    tls_config:
      ca_file: /etc/prometheus/loopd-ca.crt
      server_name: loopd
    # With [server.auth] protect_metrics = true, give Prometheus a viewer token:
    # authorization:
    #   credentials_file: /etc/prometheus/loopd-token
    static_configs:
      - targets: ["loopd:8080"]
