#!/usr/bin/env bash
# The OpenGL libraries the GPU machine's image lacks (glvnd's EGL / GL / GLES front ends and the
# Vulkan loader; the NVIDIA driver there supplies the vendor side), as amd64 .deb files in .gl/
# (git-ignored), for gimwarp.play there with MUJOCO_GL=egl. Run here, in the project's root:
#     bash scripts/fetch_gl_debs.sh
# A device call then carries ".gl" and starts with: for f in .gl/*.deb; do dpkg -x "$f" /; done; ldconfig
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
grep -qx '/.gl/' .git/info/exclude 2>/dev/null || echo '/.gl/' >> .git/info/exclude
lists=$(mktemp -d)
mkdir -p .gl "$lists/partial"
o=(-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 "-oDir::State::Lists=$lists")
apt-get "${o[@]}" update > /dev/null
(cd .gl && apt-get "${o[@]}" download libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2)
rm -rf "$lists"
ls -la .gl
