---
# hadolint settings for docker/Dockerfile (run by scripts/check-deploy.sh).
# Any finding at "info" level or above fails the check.
failure-threshold: info
ignored:
  # DL3008 (pin apt package versions): Debian keeps only the newest build of a package in a
  # suite, so `curl=<version>` stops resolving as soon as a security update lands and the
  # image can no longer be rebuilt. The base image tag (debian:bookworm-slim) pins the
  # release instead, and every rebuild picks up Debian's security fixes.
  - DL3008
