#!/usr/bin/env bash
# System libraries for `mapl render` (headless OpenGL through EGL). Rendering is optional: this script never
# fails the install; it installs the packages when it can (root with apt-get) and otherwise says what to install.
set -euo pipefail

# ldconfig lives in /sbin, which is not always on a user's PATH; read its list whole (no grep -q: with pipefail
# an early exit of grep could fail the pipe)
libs="$( (ldconfig -p || /sbin/ldconfig -p) 2>/dev/null || true)"
case "$libs" in
    *libEGL.so.1*) exit 0 ;;
esac

if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "install_system_deps: installing libegl1 libgl1-mesa-dri (headless OpenGL for mapl render)"
    if apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libgl1-mesa-dri; then
        exit 0
    fi
    echo "install_system_deps: apt-get failed; mapl render needs libegl1 libgl1-mesa-dri" >&2
    exit 0
fi

cat >&2 <<'MSG'
install_system_deps: libEGL.so.1 not found; `mapl render` (optional) needs headless OpenGL:
  Debian/Ubuntu: sudo apt-get install libegl1 libgl1-mesa-dri        (EGL, the default MUJOCO_GL=egl)
  or:            sudo apt-get install libosmesa6, then MUJOCO_GL=osmesa
Everything else works without them.
MSG
exit 0
