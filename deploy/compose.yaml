# loopd with Prometheus and Grafana (README "Deploying", recipe 2). From this folder:
#
#   mkdir -p tls vocab && cp ~/.cache/loopd/vocab/*.safetensors vocab/    # optional: loop closure
#   openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 365 -subj /CN=loopd \
#     -addext "subjectAltName=DNS:loopd,DNS:localhost,IP:127.0.0.1" \
#     -addext "basicConstraints=critical,CA:FALSE" -keyout tls/tls.key -out tls/tls.crt
#   chmod 0644 tls/tls.key     # readable by the container's user (uid 10001); or chown 10001
#   podman-compose build loopd                        # or: docker compose build loopd
#   podman-compose run --rm loopd token create --role admin --name me    # prints the token once
#   podman-compose up -d
#
# loopd answers on 127.0.0.1:50051 (gRPC) and 127.0.0.1:8080 (HTTP), both TLS; Prometheus on
# 127.0.0.1:9090 and Grafana on 127.0.0.1:3000 (dashboard "loopd", provisioned; log in as admin
# with GF_ADMIN_PASSWORD, default "admin", which Grafana asks to change). Every port is published on
# loopback only: put a reverse proxy or a firewall rule in front to reach them from elsewhere.

services:
  loopd:
    image: localhost/loopd:latest
    build:
      context: ..
      dockerfile: deploy/Containerfile
      args:
        TARGET: cpu
    environment:
      LOOPD_TLS_CERT: /etc/loopd/tls/tls.crt
      LOOPD_TLS_KEY: /etc/loopd/tls/tls.key
      LOOPD_PIPELINE_BACKEND: ${LOOPD_PIPELINE_BACKEND:-auto}
    ports:
      - "127.0.0.1:50051:50051"
      - "127.0.0.1:8080:8080"
    volumes:
      - loopd-data:/var/lib/loopd
      - ./tls:/etc/loopd/tls:ro
      - ./vocab:/usr/share/loopd/vocab:ro
    healthcheck:
      test: ["CMD", "loopd", "healthcheck"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 120s
    stop_grace_period: 30s
    restart: unless-stopped

  prometheus:
    image: docker.io/prom/prometheus:v3.5.0
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=30d
    volumes:
      - ./monitoring/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./tls/tls.crt:/etc/prometheus/loopd-ca.crt:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:9090:9090"
    depends_on:
      - loopd
    restart: unless-stopped

  grafana:
    image: docker.io/grafana/grafana:12.1.0
    environment:
      GF_SECURITY_ADMIN_PASSWORD: ${GF_ADMIN_PASSWORD:-admin}
      GF_USERS_ALLOW_SIGN_UP: "false"
      GF_ANALYTICS_REPORTING_ENABLED: "false"
    volumes:
      - ./monitoring/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./monitoring/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "127.0.0.1:3000:3000"
    depends_on:
      - prometheus
    restart: unless-stopped

volumes:
  loopd-data:
  prometheus-data:
  grafana-data:
