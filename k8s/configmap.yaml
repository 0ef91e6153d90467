---
# Settings for aquadepth serve, read by the Deployment through envFrom. Every key is one of
# the binary's AQUADEPTH_* variables (`aquadepth serve --help` lists them with their flags);
# tests/deploy_manifests.rs checks that each name and value is one the binary accepts.
# Pods read this at start: after editing, `kubectl rollout restart deployment/aquadepth`.
#
# Not here on purpose:
# - AQUADEPTH_WORKERS and AQUADEPTH_INTRA_THREADS are set in deployment.yaml, where the
#   worker count is taken from the container's CPU limit.
# - AQUADEPTH_MODELS, AQUADEPTH_DEFAULT_MODEL: unset serves the native `prior` and the
#   ONNX `prior-onnx` compiled into the binary. To serve a UDepth export mounted at
#   /models/udepth (see k8s/README.md), add for example
#     AQUADEPTH_MODELS: /models/udepth
#     AQUADEPTH_DEFAULT_MODEL: <the name in the export's manifest>
# - AQUADEPTH_API_KEYS_FILE: point it at a mounted Secret file to require bearer tokens.
apiVersion: v1
kind: ConfigMap
metadata:
  name: aquadepth
  labels:
    app.kubernetes.io/name: aquadepth
data:
  # All interfaces, on the port that the Deployment's probes and the Service use.
  AQUADEPTH_ADDR: "0.0.0.0:8080"
  AQUADEPTH_LOG_FORMAT: "json"
  # Jobs waiting per pool beyond the running ones; a full queue answers 503 at once, so that
  # clients retry on another pod instead of piling up latency on this one.
  AQUADEPTH_QUEUE_CAPACITY: "32"
  AQUADEPTH_QUEUE_TIMEOUT_MS: "30000"
  # Dynamic batching off: on CPU one frame per session keeps latency lowest.
  AQUADEPTH_MAX_BATCH: "1"
  AQUADEPTH_BATCH_WAIT_US: "2000"
  AQUADEPTH_WORKER_NICE: "0"
  AQUADEPTH_MAX_BODY_BYTES: "67108864"
  # Bytes of request bodies admitted and not yet finished, across all pools (503 beyond).
  # 512 MiB of bodies leaves about 1.5 GiB of deployment.yaml's 2 GiB memory limit for the
  # decoded frames and working buffers of the running jobs (a 33 MP frame decodes to ~100 MB
  # of RGB and ~400 MB of f32 planes); a test checks that the budget stays under the limit.
  AQUADEPTH_MAX_QUEUED_BYTES: "536870912"
  AQUADEPTH_MAX_PIXELS: "33177600"
  # Drain time after SIGTERM. Keep deployment.yaml's terminationGracePeriodSeconds above this
  # plus the preStop pause (a test checks it).
  AQUADEPTH_SHUTDOWN_GRACE_S: "25"
