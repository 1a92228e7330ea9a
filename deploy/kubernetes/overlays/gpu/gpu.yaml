apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: loopd
spec:
  template:
    spec:
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: loopd
          env:
            - name: LOOPD_CONFIG
              value: /etc/loopd/loopd.toml
            # The NVIDIA container runtime mounts the driver's Vulkan ICD with "graphics".
            - name: NVIDIA_DRIVER_CAPABILITIES
              value: compute,utility,graphics
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              cpu: "4"
              memory: 12Gi
              nvidia.com/gpu: "1"
