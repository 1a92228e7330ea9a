# loopd on Kubernetes: one writer (SQLite) as a StatefulSet with a PersistentVolumeClaim, Services
# for gRPC and HTTP, the configuration from a ConfigMap, TLS and the admin token from Secrets that
# you create first (README "Deploying", recipe 3):
#
#   kubectl create namespace loopd
#   kubectl -n loopd create secret tls loopd-tls --cert=tls.crt --key=tls.key
#   kubectl -n loopd create secret generic loopd-tokens --from-literal=admin="$(loopd token generate)"
#   kubectl apply -k deploy/kubernetes/base        # or overlays/gpu, overlays/monitoring
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: loopd
labels:
  - pairs:
      app.kubernetes.io/name: loopd
      app.kubernetes.io/part-of: loopd
    includeSelectors: true
resources:
  - statefulset.yaml
  - services.yaml
configMapGenerator:
  - name: loopd-config
    files:
      - loopd.toml
images:
  - name: loopd
    newName: localhost/loopd
    newTag: latest
