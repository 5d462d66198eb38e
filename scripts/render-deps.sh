#!/usr/bin/env bash
# Debian's libraries for MuJoCo's offscreen rendering on the CPU (amr-ray render, the
# dashboard's agent videos): EGL with Mesa's software driver (MUJOCO_GL=egl, the default),
# and OSMesa as the fallback (MUJOCO_GL=osmesa). Installs what is missing when run as root;
# otherwise says what to install. Safe to run again.
set -euo pipefail
need=()
ldconfig -p | grep -q 'libEGL.so.1 ' || need+=(libegl1)
ldconfig -p | grep -q 'libEGL_mesa.so.0 ' || need+=(libegl-mesa0)
[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1 \
    || need+=(libgl1-mesa-dri)
ldconfig -p | grep -q 'libOSMesa.so' || need+=(libosmesa6)
if [ "${#need[@]}" -eq 0 ]; then
    exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
else
    echo "render-deps.sh: missing ${need[*]} (apt-get install ${need[*]}); videos will not render" >&2
fi
