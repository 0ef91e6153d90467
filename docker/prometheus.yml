---
# Prometheus configuration for docker/compose.yaml: scrape the aquadepth service's /metrics
# (request counts and latency, queue depth and wait, inference time, batch sizes, rejections).
global:
  scrape_interval: 15s
  evaluation_interval: 15s
scrape_configs:
  - job_name: aquadepth
    metrics_path: /metrics
    # With AQUADEPTH_API_KEYS_FILE set, /metrics needs a bearer token too: add
    # `authorization: {credentials_file: /etc/prometheus/aquadepth-token}` and mount the file.
    static_configs:
      # The compose service name and the container port.
      - targets: ["aquadepth:8080"]
