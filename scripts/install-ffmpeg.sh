#!/usr/bin/env bash
# Installs Debian's ffmpeg package when `ffmpeg` is not on PATH: the live camera sources
# (`aquadepth serve --source`) and `aquadepth client stream --input URL` decode through it.
# Prints the ffmpeg it found or installed. Needs root or sudo for apt-get.
set -euo pipefail
if ! command -v ffmpeg >/dev/null 2>&1; then
    sudo=""
    [ "$(id -u)" -eq 0 ] || sudo="sudo"
    echo "install-ffmpeg: installing Debian's ffmpeg package" >&2
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends ffmpeg
fi
echo "install-ffmpeg: $(command -v ffmpeg) ($(ffmpeg -hide_banner -version | head -n 1))" >&2
