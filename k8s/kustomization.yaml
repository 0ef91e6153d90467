---
# Default deployment: kubectl apply -k k8s/
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - deployment.yaml
  - service.yaml
  # CPU autoscaling. To scale on queue depth as well, replace this line by
  # hpa-queue-depth.yaml (same HPA name, so it replaces rather than adds one; needs
  # prometheus-adapter, see k8s/README.md). It is kept out of the default because it
  # depends on a metrics pipeline that a plain cluster does not have.
  - hpa.yaml
  - pdb.yaml
# Point this at the image you pushed: add `newName: <registry>/aquadepth` and set newTag
# (or: kustomize edit set image aquadepth=<registry>/aquadepth:<tag>).
images:
  - name: aquadepth
    newTag: 0.1.0
# The GPU variant (k8s/gpu: nvidia.com/gpu limits, GPU node pool, CUDA first):
# components:
#   - gpu
