---
# yamllint settings for docker/ and k8s/ (run by scripts/check-deploy.sh with --strict, so
# warnings fail too).
extends: default
rules:
  # Manifests carry explanatory comments; 100 columns keeps them readable side by side.
  line-length:
    max: 100
  # Flow sequences such as ["serve"] are idiomatic in manifests; keep them tidy.
  brackets:
    min-spaces-inside: 0
    max-spaces-inside: 0
  braces:
    min-spaces-inside: 0
    max-spaces-inside: 1
  # Kubernetes and Compose keys such as `on` do not occur here; only true/false allowed.
  truthy:
    allowed-values: ["true", "false"]
    check-keys: true
