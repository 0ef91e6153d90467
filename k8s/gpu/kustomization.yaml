---
# GPU variant of the deployment, as a Kustomize component: one NVIDIA GPU per pod on a GPU
# node pool, CUDA first. Turn it on in k8s/kustomization.yaml by uncommenting
#   components:
#     - gpu
# (the default stays CPU; scripts/check-deploy.sh renders and validates both). Needs the
# NVIDIA device plugin (it advertises nvidia.com/gpu) and GPU nodes labelled and tainted as in
# deployment-gpu.yaml; adjust both to your cluster's GPU pool (k8s/README.md).
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
patches:
  - path: deployment-gpu.yaml
  - path: configmap-gpu.yaml
