# One loopd server. SQLite allows one writer, so replicas stays 1 (several replicas need the
# PostgreSQL store). The admin token of the Secret loopd-tokens is imported into the store by an
# init container on every start (idempotent), so the server, listening beyond loopback, starts
# with TLS and a token as it requires.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: loopd
spec:
  serviceName: loopd-headless
  replicas: 1
  podManagementPolicy: OrderedReady
  updateStrategy:
    type: RollingUpdate
  selector:
    matchLabels:
      app.kubernetes.io/component: server
  template:
    metadata:
      labels:
        app.kubernetes.io/component: server
    spec:
      automountServiceAccountToken: false
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      initContainers:
        - name: import-token
          image: loopd
          imagePullPolicy: IfNotPresent
          args:
            - token
            - import
            - --role=admin
            - --name=kubernetes-admin
            - --file=/etc/loopd/tokens/admin
          env:
            - name: LOOPD_CONFIG
              value: /etc/loopd/loopd.toml
          securityContext: &restricted
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          resources:
            requests:
              cpu: 50m
              memory: 64Mi
            limits:
              cpu: 500m
              memory: 256Mi
          volumeMounts:
            - name: data
              mountPath: /var/lib/loopd
            - name: config
              mountPath: /etc/loopd/loopd.toml
              subPath: loopd.toml
              readOnly: true
            - name: tokens
              mountPath: /etc/loopd/tokens
              readOnly: true
      containers:
        - name: loopd
          image: loopd
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          env:
            - name: LOOPD_CONFIG
              value: /etc/loopd/loopd.toml
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: http
              containerPort: 8080
              protocol: TCP
          # The models load before the ports open: allow a few minutes on a slow node.
          startupProbe:
            httpGet:
              path: /livez
              port: http
              scheme: HTTPS
            periodSeconds: 5
            failureThreshold: 60
          livenessProbe:
            httpGet:
              path: /livez
              port: http
              scheme: HTTPS
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 3
          # /readyz (the store takes writes; the same state gRPC health serves), asked over TLS with
          # the served certificate pinned: the kubelet's own gRPC probe cannot speak TLS.
          readinessProbe:
            exec:
              command: ["loopd", "healthcheck", "--timeout=4s"]
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "4"
              memory: 6Gi
          securityContext: *restricted
          volumeMounts:
            - name: data
              mountPath: /var/lib/loopd
            - name: config
              mountPath: /etc/loopd/loopd.toml
              subPath: loopd.toml
              readOnly: true
            - name: tls
              mountPath: /etc/loopd/tls
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: config
          configMap:
            name: loopd-config
        - name: tls
          secret:
            secretName: loopd-tls
        - name: tokens
          secret:
            secretName: loopd-tokens
            items:
              - key: admin
                path: admin
        - name: tmp
          emptyDir:
            sizeLimit: 256Mi
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 20Gi
