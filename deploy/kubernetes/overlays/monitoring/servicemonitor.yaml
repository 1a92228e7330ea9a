apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: loopd
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: loopd
      loopd.io/scrape: "true"
  endpoints:
    - port: http
      scheme: https
      path: /metrics
      interval: 15s
      tlsConfig:
        serverName: loopd-http.loopd.svc
        ca:
          secret:
            name: loopd-tls
            key: tls.crt
