# loopd on a GPU node: the image built with TARGET=gpu (wgpu + the Vulkan loader), one
# nvidia.com/gpu (NVIDIA's device plugin or GPU operator), device = "wgpu" in the configuration.
#   podman build -f deploy/Containerfile --build-arg TARGET=gpu -t localhost/loopd:gpu .
#   kubectl apply -k deploy/kubernetes/overlays/gpu
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
configMapGenerator:
  - name: loopd-config
    behavior: replace
    files:
      - loopd.toml
images:
  - name: loopd
    newName: localhost/loopd
    newTag: gpu
patches:
  - path: gpu.yaml
