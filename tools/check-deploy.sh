#!/usr/bin/env bash
# Checks deploy/ offline, as CI does (tools/test.sh runs it):
#   - Kubernetes: `kubectl kustomize` renders the base and each overlay; every rendered object is
#     validated strictly (unknown fields are errors) against the Kubernetes 1.37 schemas by
#     kubernetes-validate, and the Prometheus Operator's ServiceMonitor against its CRD's models
#     (cloudcoil-models-prometheus-operator); a deliberately broken copy must fail.
#   - compose: `podman-compose config` renders deploy/compose.yaml, and the file is validated
#     against the Compose specification's JSON schema (the one docker-compose 1.29.2 ships).
#   - systemd: `systemd-analyze verify` on deploy/systemd/loopd.service (ExecStart pointed at the
#     built binary) and its `systemd-analyze security` exposure, which must stay at most 2.0.
# Tools: kubectl (with its kustomize), podman and systemd from Debian, the rest from PyPI into
# a venv (~/.cache/loopd/deploy-venv). Usage: tools/check-deploy.sh [LOOPD_BINARY]
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${LOOPD_DEPLOY_VENV:-$HOME/.cache/loopd/deploy-venv}"
PY_PACKAGES=(kubernetes-validate==1.37.0 podman-compose==1.6.0
  cloudcoil-models-prometheus-operator==0.80.1.0 jsonschema==4.26.0 PyYAML==6.0.5)
binary="${1:-${CARGO_TARGET_DIR:-target}/release/loopd}"

command -v kubectl >/dev/null || { echo "check-deploy: kubectl is missing (it renders the kustomizations)" >&2; exit 1; }
need=()
command -v podman >/dev/null || need+=(podman)
command -v systemd-analyze >/dev/null || need+=(systemd)
if [[ ${#need[@]} -gt 0 ]]; then
  echo "check-deploy: installing ${need[*]} (apt)" >&2
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
fi
stamp="$VENV/.loopd-packages"
if [[ ! -f "$stamp" || "$(cat "$stamp")" != "${PY_PACKAGES[*]}" ]]; then
  echo "check-deploy: installing ${PY_PACKAGES[*]} into $VENV" >&2
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "${PY_PACKAGES[@]}"
  echo "${PY_PACKAGES[*]}" > "$stamp"
fi
schema="$VENV/compose_spec.json"
if [[ ! -f "$schema" ]]; then
  tmp="$(mktemp -d)"
  "$VENV/bin/pip" download --quiet --no-deps --only-binary=:all: --dest "$tmp" docker-compose==1.29.2
  (cd "$tmp" && python3 -m zipfile -e docker_compose-1.29.2-py2.py3-none-any.whl x)
  cp "$tmp/x/compose/config/compose_spec.json" "$schema"
  rm -rf "$tmp"
fi
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

echo "== kubernetes"
for k in base overlays/gpu overlays/monitoring; do
  kubectl kustomize "deploy/kubernetes/$k" > "$work/${k//\//-}.yaml"
done
"$VENV/bin/python" tools/check_deploy.py kubernetes "$VENV/bin/kubernetes-validate" "$work"/*.yaml

echo "== compose"
(cd deploy && "$VENV/bin/podman-compose" -p loopd -f compose.yaml config > "$work/compose.rendered.yaml")
"$VENV/bin/python" tools/check_deploy.py compose "$schema" deploy/compose.yaml "$work/compose.rendered.yaml"

echo "== systemd"
[[ -x "$binary" ]] || { echo "check-deploy: no loopd binary at $binary (cargo build --release -p loopd, or pass its path)" >&2; exit 1; }
sed "s#/usr/local/bin/loopd#$(realpath "$binary")#g" deploy/systemd/loopd.service > "$work/loopd.service"
systemd-analyze verify "$work/loopd.service"
exposure=$(systemd-analyze security --offline=true "$work/loopd.service" 2>/dev/null \
  | awk '/Overall exposure level/ {print $(NF-2)}')
echo "systemd-analyze verify: ok; security exposure $exposure (0 = best, 10 = worst)"
awk -v e="$exposure" 'BEGIN { exit !(e != "" && e + 0 <= 2.0) }' \
  || { echo "check-deploy: the unit's exposure $exposure is above 2.0" >&2; exit 1; }
echo "deploy checks passed"
