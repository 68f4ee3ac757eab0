#!/usr/bin/env bash
# Optional system packages, each checked on its own: libEGL for `mapl render` (headless OpenGL) and Chromium
# for the browser test of `mapl ui`. This script never fails the install; it installs what is missing when it
# can (root with apt-get) and otherwise says what to install.
set -euo pipefail

can_apt() { [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; }
updated=""
apt_install() {  # apt_install WHAT PACKAGE...: 0 when installed
    local what="$1"; shift
    echo "install_system_deps: installing $* ($what)"
    if [ -z "$updated" ]; then
        apt-get update -qq || true
        updated=1
    fi
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@"
}

# ldconfig lives in /sbin, which is not always on a user's PATH; read its list whole (no grep -q: with pipefail
# an early exit of grep could fail the pipe)
libs="$( (ldconfig -p || /sbin/ldconfig -p) 2>/dev/null || true)"
case "$libs" in
    *libEGL.so.1*) ;;
    *)
        if can_apt; then
            apt_install "headless OpenGL for mapl render" libegl1 libgl1-mesa-dri \
                || echo "install_system_deps: apt-get failed; mapl render needs libegl1 libgl1-mesa-dri" >&2
        else
            cat >&2 <<'MSG'
install_system_deps: libEGL.so.1 not found; `mapl render` (optional) needs headless OpenGL:
  Debian/Ubuntu: sudo apt-get install libegl1 libgl1-mesa-dri        (EGL, the default MUJOCO_GL=egl)
  or:            sudo apt-get install libosmesa6, then MUJOCO_GL=osmesa
Everything else works without them.
MSG
        fi
        ;;
esac

if [ ! -x /usr/bin/chromium ]; then
    if can_apt; then
        apt_install "headless browser for the mapl ui test" chromium \
            || echo "install_system_deps: apt-get failed; the mapl ui browser test needs chromium" >&2
    else
        echo "install_system_deps: /usr/bin/chromium not found; the mapl ui browser test (optional) skips" \
            "without it (Debian/Ubuntu: sudo apt-get install chromium)" >&2
    fi
fi
exit 0
