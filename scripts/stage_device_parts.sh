#!/usr/bin/env bash
# The shared stage.sh splits the GPU machine's packages in two halves of 46 MB; with results/ in
# the tracked tree (34 MB and growing) a half no longer fits the 64 MiB a device call carries. This
# re-splits the same archive (stage.sh must have run), with Warp's CPU compiler added, in N parts
# (6 since session 26: 22 MB each, so that the tree, the last part and a checkpoint fit one call):
#     bash scripts/stage_device_parts.sh [N]    # writes .devstage/p0 .. p(N-2) and .devstage/b
# Then, on the device, back to back (a machine stays warm only ~30 s after a call):
#     calls 1 .. N-1: carry [".devstage/pK"]  command: bash .devstage/pK/recv.sh
#     call N:         carry [".devstage/b"]   command: source .devstage/b/activate.sh && <your command>
# (the tree's size plus one part must stay under 64 MiB: `git ls-files -z | xargs -0 du -cb | tail -1`).
set -euo pipefail
n=${1:-3}
[[ $n =~ ^[0-9]+$ && $n -ge 2 && $n -le 9 ]] || { echo "N must be 2..9, got '$n'" >&2; exit 2; }
root=$(git rev-parse --show-toplevel)
cd "$root"
key=$(sha256sum scripts/requirements-device.txt | cut -c1-16)
archive=${XDG_CACHE_HOME:-$HOME/.cache}/gimwarp-devstage/$key/site.tar.xz
[[ -s $archive ]] || { echo "no $archive: run GIMWARP_DEVICE_REQS=scripts/requirements-device.txt bash ../shared/device/stage.sh first" >&2; exit 1; }
# stage.sh leaves out Warp's CPU compiler (warp/bin/warp-clang.so); the CUDA-vs-CPU checks in
# gpu_tests/ need it. warp-lang's wheel is not tied to a Python version, so this machine's copy is the
# device's: packed apart once, as a second xz stream after the site's (activate.sh reads both: tar -i).
clang=$(dirname "$archive")/warp-clang.tar.xz
if [[ ! -s $clang ]]; then
  py=python3; [ -x .venv/bin/python ] && py=.venv/bin/python
  want=$(sed -n 's/^warp-lang==//p' scripts/requirements-device.txt)
  have=$($py -c "import warp; print(warp.config.version)")
  [ "$want" = "$have" ] || { echo "warp-clang.so: this machine has warp $have, the device list pins $want" >&2; exit 1; }
  tmp=$(mktemp -d)
  mkdir -p "$tmp/warp/bin"
  cp "$($py -c "import os, warp; print(os.path.dirname(warp.__file__))")/bin/warp-clang.so" "$tmp/warp/bin/"
  tar -C "$tmp" -cf - warp | xz -T0 -6 > "$clang.tmp" && mv "$clang.tmp" "$clang"
  rm -rf "$tmp"
fi
rm -rf .devstage && mkdir -p .devstage/b
cat "$archive" "$clang" > .devstage/site.tar.xz
split -n "$n" -d .devstage/site.tar.xz .devstage/part
last=$(printf 'part%02d' $((n - 1)))
for ((k = 0; k < n - 1; k++)); do
  mkdir -p .devstage/p$k && mv .devstage/part$(printf '%02d' $k) .devstage/p$k/
  cat > .devstage/p$k/recv.sh <<'RECV'
#!/usr/bin/env bash
# Device side: keep this part outside the working tree until the last call brings the last one.
set -e
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$HOME/devstage" && cp "$here"/part?? "$HOME/devstage/" && ls -la "$HOME/devstage"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
RECV
  chmod +x .devstage/p$k/recv.sh
done
mv .devstage/$last .devstage/b/
sha256sum .devstage/site.tar.xz | cut -d' ' -f1 > .devstage/b/sha256
rm .devstage/site.tar.xz
{ echo "_n=$n _last=$last"; cat <<'ACT'
# Device side: `source .devstage/b/activate.sh` unpacks the packages once per machine into
# $HOME/site and puts them (and the project's root) on PYTHONPATH. Safe to source again.
_b=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
if [[ ! -f $HOME/site/.ok || "$(cat $HOME/site/.ok)" != "$(cat "$_b/sha256")" ]]; then
  _parts=()
  for ((_k = 0; _k < _n - 1; _k++)); do
    _p=$HOME/devstage/$(printf 'part%02d' $_k)
    if [[ ! -f $_p ]]; then
      echo "activate: $_p is not on this machine (it was given back?): make the recv calls again" >&2; return 1
    fi
    _parts+=("$_p")
  done
  cat "${_parts[@]}" "$_b/$_last" > $HOME/devstage/site.tar.xz
  if [[ "$(sha256sum $HOME/devstage/site.tar.xz | cut -d' ' -f1)" != "$(cat "$_b/sha256")" ]]; then
    echo "activate: parts do not match (staged from another build?): stage again and repeat the recv calls" >&2; return 1
  fi
  rm -rf $HOME/site && mkdir -p $HOME/site && xz -T0 -dc $HOME/devstage/site.tar.xz | tar -x -i -C $HOME/site \
    || return 1
  # The bytecode pip writes at install (stage.sh installs with --no-compile, on another Python):
  # without it every process compiles these packages from source, and an image that sets
  # PYTHONDONTWRITEBYTECODE never keeps the result. Compiled by the Python that runs the project.
  # If the image's own torch has no bytecode either (an installer that skips it), all of it goes
  # to one cache tree, PYTHONPYCACHEPREFIX (Python then reads no __pycache__ folder), with the
  # image's packages the project imports.
  _t=$(date +%s)
  _torch=$(python -c "import importlib.util as u, os; print(os.path.dirname(u.find_spec('torch').origin))")
  _dirs=($HOME/site)
  _torch_pyc=$(ls "$_torch"/__pycache__/*.pyc 2>/dev/null | wc -l)
  if [ "$_torch_pyc" = 0 ]; then
    for _m in torch torchgen functorch sympy mpmath numpy networkx scipy PIL jinja2 markupsafe fsspec \
        filelock triton yaml typing_extensions.py packaging; do
      [ -e "$(dirname "$_torch")/$_m" ] && _dirs+=("$(dirname "$_torch")/$_m")
    done
    mkdir -p $HOME/pycache && echo "prefix" > $HOME/site/.pycache_prefix
    export PYTHONPYCACHEPREFIX=$HOME/pycache
  fi
  python -m compileall -q -j 0 "${_dirs[@]}" > /dev/null 2>&1 || true
  cat "$_b/sha256" > $HOME/site/.ok
  echo "activate: unpacked into $HOME/site; bytecode of ${#_dirs[@]} folder(s) compiled in" \
    "$(( $(date +%s) - _t )) s (PYTHONDONTWRITEBYTECODE=${PYTHONDONTWRITEBYTECODE:-unset};" \
    "torch's own bytecode: $_torch_pyc files)"
fi
[ -f $HOME/site/.pycache_prefix ] && export PYTHONPYCACHEPREFIX=$HOME/pycache
export PYTHONPATH=$HOME/site:$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
ACT
} > .devstage/b/activate.sh
du -sh .devstage/*
