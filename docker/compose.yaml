---
# aquadepth plus Prometheus scraping its /metrics. From the repository root:
#   docker compose -f docker/compose.yaml up --build
# Service: http://localhost:8080 (try /docs); Prometheus: http://localhost:9090
name: aquadepth
services:
  aquadepth:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: aquadepth:0.1.0
    ports:
      - "8080:8080"
    environment:
      # The image already sets AQUADEPTH_ADDR=0.0.0.0:8080 and JSON logs; these are the
      # settings people change most (all of them: docker/README.md).
      AQUADEPTH_QUEUE_CAPACITY: "32"
      AQUADEPTH_SHUTDOWN_GRACE_S: "25"
      # To serve a UDepth export, mount it (volumes below) and name it:
      # AQUADEPTH_MODELS: /models/udepth
    # volumes:
    #   - /path/to/export:/models/udepth:ro
    # Docker's default is 10 s before SIGKILL; the service drains for up to
    # AQUADEPTH_SHUTDOWN_GRACE_S (25 s) after SIGTERM.
    stop_grace_period: 35s
    # The same hardening as the Kubernetes manifests: read-only root, no capabilities.
    read_only: true
    tmpfs:
      - /tmp
    cap_drop:
      - ALL
    security_opt:
      - no-new-privileges:true
    # One container is one machine's worth of sessions: give it the cores it sizes for.
    # cpus: "4"
    restart: unless-stopped

  # The GPU variant, only with `--profile gpu`; needs the NVIDIA container toolkit:
  #   docker compose -f docker/compose.yaml --profile gpu up --build aquadepth-gpu
  aquadepth-gpu:
    profiles: ["gpu"]
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        ORT_REQUIREMENTS: docker/onnxruntime-gpu-requirements.txt
        RUNTIME_IMAGE: nvidia/cuda:13.0.1-cudnn-runtime-ubuntu24.04
        EXECUTION_PROVIDERS: cuda,cpu
    image: aquadepth:0.1.0-gpu
    ports:
      - "8081:8080"
    environment:
      # One GPU runs a model's sessions; two workers keep it fed while one is between runs.
      AQUADEPTH_WORKERS: "2"
      AQUADEPTH_QUEUE_CAPACITY: "64"
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    stop_grace_period: 35s
    read_only: true
    tmpfs:
      - /tmp
    cap_drop:
      - ALL
    security_opt:
      - no-new-privileges:true
    restart: unless-stopped

  prometheus:
    image: prom/prometheus:v3.5.0
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.retention.time=7d
    ports:
      - "9090:9090"
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    depends_on:
      aquadepth:
        condition: service_healthy
    restart: unless-stopped

volumes:
  prometheus-data: {}
