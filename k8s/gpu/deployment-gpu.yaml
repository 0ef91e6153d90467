---
# One GPU per pod: the sessions of every ONNX model run on it (AQUADEPTH_EXECUTION_PROVIDERS,
# configmap-gpu.yaml); the CPUs decode, enhance and encode around it.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: aquadepth
spec:
  template:
    spec:
      nodeSelector:
        nvidia.com/gpu.present: "true"
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: aquadepth
          # The GPU image (docker/Dockerfile with the GPU build arguments, docker/README.md),
          # under its own name so that k8s/kustomization.yaml's `images` leaves it alone.
          image: aquadepth-gpu:0.1.0
          env:
            # Two sessions on the one GPU: one runs while the other's frame is prepared.
            - name: AQUADEPTH_WORKERS
              value: "2"
              valueFrom: null
          resources:
            requests:
              cpu: "4"
              memory: 4Gi
              nvidia.com/gpu: "1"
            limits:
              cpu: "4"
              memory: 4Gi
              nvidia.com/gpu: "1"
