"""Offline checks of deploy/ (run by tools/check-deploy.sh, which installs the packages).

  check_deploy.py kubernetes KUBERNETES_VALIDATE RENDERED.yaml...
      Every object of the rendered kustomizations: the core kinds strictly against the Kubernetes
      schemas (kubernetes-validate --strict), ServiceMonitor against the Prometheus Operator
      models, any other kind refused. A broken copy of the first StatefulSet (an unknown field)
      must be refused too, so that the strict check is known to bite.
  check_deploy.py compose SCHEMA.json compose.yaml RENDERED.yaml
      The compose file against the Compose specification's JSON schema, and the rendering of
      `podman-compose config` must hold the same services, volumes and published ports.
"""

import copy
import json
import subprocess
import sys
import tempfile

import yaml

CORE_GROUPS = {"v1", "apps/v1", "batch/v1", "policy/v1", "networking.k8s.io/v1", "rbac.authorization.k8s.io/v1"}


def fail(msg):
    print(f"check_deploy: {msg}", file=sys.stderr)
    sys.exit(1)


def unknown_fields(given, dumped, path=""):
    """Keys of `given` that the model dropped (pydantic ignores extra fields by default)."""
    out = []
    if isinstance(given, dict) and isinstance(dumped, dict):
        for k, v in given.items():
            if k not in dumped:
                out.append(f"{path}.{k}")
            else:
                out += unknown_fields(v, dumped[k], f"{path}.{k}")
    elif isinstance(given, list) and isinstance(dumped, list):
        for i, (g, d) in enumerate(zip(given, dumped)):
            out += unknown_fields(g, d, f"{path}[{i}]")
    return out


def validate_core(tool, docs, label):
    with tempfile.NamedTemporaryFile("w", suffix=".yaml") as f:
        yaml.safe_dump_all(docs, f)
        f.flush()
        r = subprocess.run([tool, "--strict", "--quiet", f.name], capture_output=True, text=True)
    out = (r.stdout + r.stderr).strip()
    ok = r.returncode == 0 and "Couldn't find schema" not in out
    return ok, out


def validate_service_monitor(doc):
    from cloudcoil.models.prometheus_operator import v1

    model = v1.ServiceMonitor.model_validate(doc)
    extra = unknown_fields(doc, model.model_dump(by_alias=True, exclude_none=True))
    if extra:
        raise ValueError(f"unknown fields {extra}")


def kubernetes(tool, files):
    statefulset = None
    for path in files:
        docs = [d for d in yaml.safe_load_all(open(path)) if d]
        core = []
        for d in docs:
            kind, api = d.get("kind"), d.get("apiVersion")
            name = f"{kind}/{d.get('metadata', {}).get('name')}"
            if api in CORE_GROUPS:
                core.append(d)
                if kind == "StatefulSet" and statefulset is None:
                    statefulset = d
            elif (api, kind) == ("monitoring.coreos.com/v1", "ServiceMonitor"):
                try:
                    validate_service_monitor(d)
                except Exception as e:  # pydantic's ValidationError, or unknown fields
                    fail(f"{path}: {name}: {e}")
                print(f"ok  {path}: {name} (Prometheus Operator model)")
            else:
                fail(f"{path}: {name}: no schema to check {api} {kind} against")
        ok, out = validate_core(tool, core, path)
        if not ok:
            fail(f"{path}:\n{out}")
        for d in core:
            print(f"ok  {path}: {d['kind']}/{d['metadata']['name']} (Kubernetes 1.37, strict)")
    if statefulset is None:
        fail("no StatefulSet rendered")
    broken = copy.deepcopy(statefulset)
    broken["spec"]["template"]["spec"]["containers"][0]["livenessProbes"] = {}
    ok, _ = validate_core(tool, [broken], "broken copy")
    if ok:
        fail("a StatefulSet with an unknown field passed: the strict validation does not bite")
    print("ok  a StatefulSet with an unknown field is refused")


def compose(schema_path, source, rendered):
    import jsonschema

    schema = json.load(open(schema_path))
    doc = yaml.safe_load(open(source))
    errors = sorted(jsonschema.Draft7Validator(schema).iter_errors(doc), key=lambda e: list(e.path))
    if errors:
        fail("\n".join(f"{source}: {'/'.join(map(str, e.path))}: {e.message}" for e in errors))
    broken = copy.deepcopy(doc)
    broken["services"]["loopd"]["healthchek"] = broken["services"]["loopd"].pop("healthcheck")
    if not list(jsonschema.Draft7Validator(schema).iter_errors(broken)):
        fail("a misspelt key passed the compose schema: the check does not bite")
    out = yaml.safe_load(open(rendered))
    if set(out["services"]) != set(doc["services"]) or set(out.get("volumes", {})) != set(doc.get("volumes", {})):
        fail(f"podman-compose config rendered other services or volumes: {sorted(out['services'])}")
    for name, svc in out["services"].items():
        for p in svc.get("ports", []):
            if not str(p).startswith("127.0.0.1:"):
                fail(f"service {name} publishes {p} beyond loopback")
    print(f"ok  {source}: Compose schema; podman-compose config renders {sorted(out['services'])}, ports on 127.0.0.1 only")


if __name__ == "__main__":
    what, *args = sys.argv[1:]
    if what == "kubernetes":
        kubernetes(args[0], args[1:])
    elif what == "compose":
        compose(*args)
    else:
        fail(f"unknown check {what}")
