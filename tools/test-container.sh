#!/usr/bin/env bash
# Builds deploy/Containerfile with podman on a machine that reaches no container registry, runs the
# image and checks it end to end:
#   - base images made locally (tools/container-base-images.sh: debootstrap + this machine's Rust),
#     `podman build --pull=never`, so nothing is ever pulled;
#   - a token created offline on the volume, TLS from a throwaway self-signed certificate, ports
#     published on 127.0.0.1 only;
#   - TUM fr1_rpy streamed from the host with loopd-client over TLS with the token, loops and the
#     trajectory checked over HTTPS, `podman healthcheck run`;
#   - the container removed and a new one started on the same volume: the same keyframes, loops
#     and trajectory;
#   - Prometheus (Debian's package) scrapes it with deploy/monitoring/prometheus.yml over TLS, and
#     answers every query of the Grafana dashboard;
#   - the server runs as uid 10001, not root;
#   - the image size and the build time printed.
# Podman from Debian with the runc runtime (crun fails on hybrid cgroups) and a containers.conf with
# `default_ulimits = []`, both set up here. Needs root (rootful podman), ../shared/data and about
# 3 GB of disk; a cold build compiles loopd inside the container (~30 min on 2 cores), later builds
# reuse the build caches.
#
# Usage: tools/test-container.sh [--keep]   (--keep leaves the image, volume and container)
# Env:   IMAGE (localhost/loopd:test), TARGET (cpu|gpu), EVERY (keyframe every N frames, 8)
set -euo pipefail
cd "$(dirname "$0")/.."
keep=false
[[ "${1:-}" == "--keep" ]] && keep=true
IMAGE="${IMAGE:-localhost/loopd:test}"
TARGET="${TARGET:-cpu}"
EVERY="${EVERY:-8}"
NAME=loopd-container-test
VOLUME=loopd-container-test-data
shared="${LOOPD_SHARED:-$(cd .. && pwd)/shared}"
data="$shared/data/tum_fr1_rpy"
[[ -d "$data" ]] || { echo "test-container: no dataset at $data (set LOOPD_SHARED)" >&2; exit 1; }

need=()
for tool in podman runc debootstrap openssl jq curl; do command -v "$tool" >/dev/null || need+=("$tool"); done
if [[ ${#need[@]} -gt 0 ]]; then
  echo "test-container: installing ${need[*]} (apt)" >&2
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
fi
work="$(mktemp -d /var/tmp/loopd-container-test.XXXXXX)"
cleanup() {
  if $keep; then
    echo "test-container: kept $NAME, $VOLUME and $work" >&2
  else
    podman rm -f "$NAME" >/dev/null 2>&1 || true
    podman volume rm -f "$VOLUME" >/dev/null 2>&1 || true
    rm -rf "$work"
  fi
}
trap cleanup EXIT
printf '[containers]\ndefault_ulimits = []\n\n[engine]\nruntime = "runc"\n' > "$work/containers.conf"
export CONTAINERS_CONF="$work/containers.conf"
step() { echo "== $*" >&2; }

step "base images (local, no registry)"
bash tools/container-base-images.sh

step "podman build (TARGET=$TARGET)"
t0=$(date +%s)
podman build --format docker --pull=never --network=host -f deploy/Containerfile -t "$IMAGE" \
  --build-arg TARGET="$TARGET" --build-arg REVISION="$(git rev-parse HEAD 2>/dev/null || echo unknown)" . \
  > "$work/build.log" 2>&1 || { tail -40 "$work/build.log" >&2; exit 1; }
build_secs=$(( $(date +%s) - t0 ))
size=$(podman image inspect "$IMAGE" --format '{{.Size}}')

step "client (host build)"
cargo build --release --quiet -p loopd-client
client="${CARGO_TARGET_DIR:-target}/release/loopd-client"

free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
grpc_port=$(free_port); http_port=$(free_port)
mkdir -p "$work/tls" "$work/vocab"
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 2 -subj /CN=localhost \
  -addext "subjectAltName=DNS:localhost,IP:127.0.0.1" -addext "basicConstraints=critical,CA:FALSE" \
  -keyout "$work/tls/tls.key" -out "$work/tls/tls.crt" 2>/dev/null
chmod 0644 "$work/tls/tls.key"   # a throwaway key, readable by the container's uid 10001
vocab="$HOME/.cache/loopd/vocab/xfeat-vlad.safetensors"
podman volume rm -f "$VOLUME" >/dev/null 2>&1 || true
podman rm -f "$NAME" >/dev/null 2>&1 || true
podman volume create "$VOLUME" >/dev/null
if [[ -f "$vocab" ]]; then
  cp "$vocab" "$work/vocab/"
else
  step "xfeat-vlad vocabulary (inside the image, from Gardens Point day_right)"
  podman run --rm --network=none -v "$shared/data:/data:ro" -v "$work/vocab:/out" --user 0 "$IMAGE" \
    vocab build --backend xfeat-vlad --every 4 --images /data/gardens_point_walking/day_right \
    --out /out/xfeat-vlad.safetensors
fi

step "token, created offline on the volume"
token=$(podman run --rm --network=none -v "$VOLUME:/var/lib/loopd" "$IMAGE" \
  token create --role admin --name container-test 2>/dev/null)

start() {
  podman run -d --name "$NAME" \
    -p "127.0.0.1:$grpc_port:50051" -p "127.0.0.1:$http_port:8080" \
    -v "$VOLUME:/var/lib/loopd" -v "$work/tls:/etc/loopd/tls:ro" -v "$work/vocab:/usr/share/loopd/vocab:ro" \
    -e LOOPD_TLS_CERT=/etc/loopd/tls/tls.crt -e LOOPD_TLS_KEY=/etc/loopd/tls/tls.key \
    -e LOOPD_PIPELINE_BACKEND=xfeat-vlad -e LOOPD_LOG=warn,loopd=info "$IMAGE" >/dev/null \
    2>>"$work/podman.log"   # podman's complaints that there is no systemd to time healthchecks
  for _ in $(seq 300); do
    curl -sf --cacert "$work/tls/tls.crt" "https://127.0.0.1:$http_port/readyz" >/dev/null 2>&1 && return 0
    if [[ "$(podman inspect "$NAME" --format '{{.State.Running}}')" != true ]]; then
      podman logs "$NAME" >&2; echo "test-container: the container exited" >&2; exit 1
    fi
    sleep 0.5
  done
  podman logs "$NAME" >&2; echo "test-container: not ready after 150 s" >&2; exit 1
}
api() { curl -sf --cacert "$work/tls/tls.crt" -H "authorization: Bearer $token" "https://127.0.0.1:$http_port$1"; }

step "serve (ports on 127.0.0.1 only)"
start
bindings=$(podman port "$NAME")
echo "$bindings" | grep -qv '^[0-9]*/tcp -> 127\.0\.0\.1:' && { echo "test-container: a port is published beyond 127.0.0.1: $bindings" >&2; exit 1; }
uid=$(podman exec "$NAME" sh -c 'cat /proc/1/status' | awk '/^Uid:/{print $2}')
[[ "$uid" != 0 ]] || { echo "test-container: the server runs as root" >&2; exit 1; }
anon=$(curl -s -o /dev/null -w '%{http_code}' --cacert "$work/tls/tls.crt" "https://127.0.0.1:$http_port/v1/sessions")
[[ "$anon" == 401 ]] || { echo "test-container: /v1/sessions without a token answered $anon, not 401" >&2; exit 1; }

step "stream TUM fr1_rpy (every $EVERY frames) over TLS with the token"
t0=$(date +%s)
"$client" stream --server "https://127.0.0.1:$grpc_port" --ca-cert "$work/tls/tls.crt" --token "$token" \
  --dataset "$data" --poses "$data/groundtruth.txt" --every "$EVERY" --name container-test --quiet \
  > "$work/client.log" 2>&1 || { cat "$work/client.log" >&2; exit 1; }
session=$(api /v1/sessions | jq -r '.sessions[0].id')
until api "/v1/sessions/$session/pipeline" | jq -e .idle >/dev/null; do sleep 2; done
idle_secs=$(( $(date +%s) - t0 ))
api "/v1/sessions/$session/pipeline" > "$work/pipeline.before.json"
api "/v1/sessions/$session/loops" | jq -S . > "$work/loops.before.json"
api "/v1/sessions/$session/trajectory" | jq -S . > "$work/trajectory.before.json"
api "/v1/sessions/$session/keyframes" | jq -S . > "$work/keyframes.before.json"
keyframes=$(jq -r .keyframes "$work/pipeline.before.json")
loops=$(jq '[.loops[] | select(.status == "accepted")] | length' "$work/loops.before.json")
poses=$(jq '.poses | length' "$work/trajectory.before.json")
[[ "$keyframes" -gt 0 && "$poses" == "$keyframes" ]] || { echo "test-container: $keyframes keyframes but $poses poses" >&2; exit 1; }
[[ "$loops" -ge 1 ]] || { echo "test-container: no loop accepted" >&2; jq -c '.loops[]' "$work/loops.before.json" >&2; exit 1; }
podman healthcheck run "$NAME" >/dev/null || { echo "test-container: podman healthcheck failed" >&2; exit 1; }
health=$(podman inspect "$NAME" --format '{{.State.Health.Status}}' 2>/dev/null || podman inspect "$NAME" --format '{{.State.Healthcheck.Status}}')

step "Prometheus scraping the container with deploy/monitoring/prometheus.yml; the dashboard's queries"
if command -v prometheus >/dev/null || { apt-get install -y -qq prometheus >/dev/null 2>&1 && command -v prometheus >/dev/null; }; then
  prom_port=$(free_port)
  # The compose file's scrape job, pointed at the published port (the certificate names localhost).
  sed -e "s#loopd:8080#127.0.0.1:$http_port#" -e "s#server_name: loopd#server_name: localhost#" \
    -e "s#/etc/prometheus/loopd-ca.crt#$work/tls/tls.crt#" -e "s#scrape_interval: 15s#scrape_interval: 1s#" \
    deploy/monitoring/prometheus.yml > "$work/prometheus.yml"
  promtool check config "$work/prometheus.yml" >/dev/null
  prometheus --config.file="$work/prometheus.yml" --storage.tsdb.path="$work/prometheus" \
    --web.listen-address="127.0.0.1:$prom_port" > "$work/prometheus.log" 2>&1 &
  prom=$!
  promq() { curl -sf -G "http://127.0.0.1:$prom_port/api/v1/query" --data-urlencode "query=$1"; }
  up=0
  for _ in $(seq 60); do
    up=$(promq 'up{job="loopd"}' 2>/dev/null | jq -r '.data.result[0].value[1] // 0' || echo 0)
    [[ "$up" == 1 ]] && break
    sleep 1
  done
  [[ "$up" == 1 ]] || { kill $prom; cat "$work/prometheus.log" >&2; echo "test-container: Prometheus never scraped loopd" >&2; exit 1; }
  sleep 3
  queries=0; with_series=0
  while IFS= read -r expr; do
    queries=$((queries + 1))
    answer=$(promq "${expr//\$__rate_interval/1m}") \
      || { kill $prom; echo "test-container: Prometheus refused the dashboard query: $expr" >&2; exit 1; }
    [[ "$(jq -r .status <<<"$answer")" == success ]] || { kill $prom; echo "test-container: $expr: $answer" >&2; exit 1; }
    [[ "$(jq '.data.result | length' <<<"$answer")" -gt 0 ]] && with_series=$((with_series + 1))
  done < <(jq -r '.panels[].targets[].expr' deploy/monitoring/grafana/dashboards/loopd.json)
  kill $prom; wait $prom 2>/dev/null || true
  prometheus_line="scrape over TLS up; $queries dashboard queries valid, $with_series with series"
else
  prometheus_line="skipped (no prometheus package)"
fi

step "new container on the same volume"
podman stop -t 20 "$NAME" >/dev/null 2>>"$work/podman.log"
podman rm "$NAME" >/dev/null 2>>"$work/podman.log"
start
for what in loops trajectory keyframes; do
  path="/v1/sessions/$session/$what"
  api "$path" | jq -S . > "$work/$what.after.json"
  cmp -s "$work/$what.before.json" "$work/$what.after.json" \
    || { echo "test-container: $path differs after the restart" >&2; diff "$work/$what.before.json" "$work/$what.after.json" | head -n 20 >&2 || true; exit 1; }
done
integrity=$(podman exec "$NAME" loopd healthcheck --verbose 2>&1 | tail -1)

echo
echo "container test passed ($IMAGE, TARGET=$TARGET)"
printf '  %-34s %s\n' "image size" "$(numfmt --to=iec --suffix=B "$size") ($size bytes)"
printf '  %-34s %s s\n' "build time" "$build_secs"
printf '  %-34s %s\n' "published ports" "$(echo $bindings)"
printf '  %-34s %s\n' "server uid" "$uid"
printf '  %-34s %s\n' "healthcheck" "$health; $integrity"
printf '  %-34s %s\n' "keyframes / poses / loops accepted" "$keyframes / $poses / $loops"
printf '  %-34s %s s\n' "stream start to pipeline idle" "$idle_secs"
printf '  %-34s %s\n' "Prometheus (Debian's)" "$prometheus_line"
printf '  %-34s %s\n' "after a new container" "loops, trajectory, keyframes identical"
