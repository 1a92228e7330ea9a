# gRPC (HTTP/2 over TLS) and HTTP (HTTPS) as separate Services, so that an ingress or a load
# balancer can treat each protocol as it needs; the headless Service names the StatefulSet's pod.
apiVersion: v1
kind: Service
metadata:
  name: loopd-grpc
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
---
apiVersion: v1
kind: Service
metadata:
  name: loopd-http
  labels:
    loopd.io/scrape: "true"
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 8080
      targetPort: http
      protocol: TCP
      appProtocol: https
---
apiVersion: v1
kind: Service
metadata:
  name: loopd-headless
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: http
      port: 8080
      targetPort: http
