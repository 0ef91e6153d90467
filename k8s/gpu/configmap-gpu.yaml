---
# GPU settings over the default ConfigMap: CUDA first, the CPU if CUDA cannot start (the
# pod then says so in its log and /models); a deeper queue, since one GPU run serves
# frames faster than the CPUs.
apiVersion: v1
kind: ConfigMap
metadata:
  name: aquadepth
data:
  AQUADEPTH_EXECUTION_PROVIDERS: "cuda,cpu"
  AQUADEPTH_QUEUE_CAPACITY: "64"
