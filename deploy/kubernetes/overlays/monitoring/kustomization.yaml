# loopd with a Prometheus Operator ServiceMonitor scraping /metrics on the loopd-http Service over
# TLS (the certificate checked against the Secret loopd-tls, whose certificate must name
# loopd-http.loopd.svc).
#   kubectl apply -k deploy/kubernetes/overlays/monitoring
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
  - servicemonitor.yaml
