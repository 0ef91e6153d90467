---
# Helm values for the prometheus-community `prometheus-adapter` chart: serve the pods'
# aquadepth_queue_depth gauge through the custom metrics API (custom.metrics.k8s.io), where
# hpa-queue-depth.yaml reads it as a Pods metric. Not a Kubernetes manifest.
#   helm install prometheus-adapter prometheus-community/prometheus-adapter \
#     --namespace monitoring -f k8s/prometheus-adapter-values.yaml
# Already running an adapter? Add the rule below to its `rules.custom` (or to the `rules:` of
# its config.yaml) instead.
prometheus:
  # Your Prometheus service; it must scrape the aquadepth pods (deployment.yaml carries the
  # prometheus.io/* annotations) and label series with `namespace` and `pod`.
  url: http://prometheus-server.monitoring.svc
  port: 80
rules:
  default: false
  custom:
    - seriesQuery: 'aquadepth_queue_depth{namespace!="",pod!=""}'
      resources:
        overrides:
          namespace: {resource: "namespace"}
          pod: {resource: "pod"}
      name:
        matches: "^aquadepth_queue_depth$"
        as: "aquadepth_queue_depth"
      # Per pod: all of its queues (one per model, plus the CPU pool if it reports one),
      # averaged over a minute so that one scrape's spike does not add pods.
      metricsQuery: 'sum(avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m])) by (<<.GroupBy>>)'
