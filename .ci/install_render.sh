#!/usr/bin/env bash
# Install what headless MuJoCo rendering needs (cprl-render, the report's gait animations,
# tests/test_render.py): EGL with Mesa's drivers, so MUJOCO_GL=egl renders without a display
# (on a machine without a GPU, through Mesa's software rasterizer llvmpipe).
# Debian's packages; a no-op when they are already installed.
set -euo pipefail
PACKAGES=(libegl1 libgl1 libgl1-mesa-dri)
if dpkg -s "${PACKAGES[@]}" >/dev/null 2>&1; then
    echo "EGL rendering libraries already installed: ${PACKAGES[*]}"
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update
$SUDO apt-get install -y "${PACKAGES[@]}"
