#!/usr/bin/env bash
# The shared stage.sh splits the GPU machine's packages in two halves of 46 MB; with results/ in
# the tracked tree (30 MB) a half no longer fits the 64 MiB a device call carries. This re-splits
# the same archive (stage.sh must have run) in three parts of 31 MB:
#     bash scripts/stage_device_thirds.sh        # writes .devstage/p0, .devstage/p1, .devstage/b
# Then, on the device, back to back (a machine stays warm only ~30 s after a call):
#     call 1: carry [".devstage/p0"]  command: bash .devstage/p0/recv.sh
#     call 2: carry [".devstage/p1"]  command: bash .devstage/p1/recv.sh
#     call 3: carry [".devstage/b"]   command: source .devstage/b/activate.sh && <your command>
set -euo pipefail
root=$(git rev-parse --show-toplevel)
cd "$root"
key=$(sha256sum scripts/requirements-device.txt | cut -c1-16)
archive=${XDG_CACHE_HOME:-$HOME/.cache}/gimwarp-devstage/$key/site.tar.xz
[[ -s $archive ]] || { echo "no $archive: run GIMWARP_DEVICE_REQS=scripts/requirements-device.txt bash ../shared/device/stage.sh first" >&2; exit 1; }
rm -rf .devstage && mkdir -p .devstage/p0 .devstage/p1 .devstage/b
split -n 3 -d "$archive" .devstage/part
mv .devstage/part00 .devstage/p0/ && mv .devstage/part01 .devstage/p1/ && mv .devstage/part02 .devstage/b/
sha256sum "$archive" | cut -d' ' -f1 > .devstage/b/sha256
for p in p0 p1; do
  cat > .devstage/$p/recv.sh <<'RECV'
#!/usr/bin/env bash
# Device side: keep this part outside the working tree until the last call brings part02.
set -e
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$HOME/devstage" && cp "$here"/part0? "$HOME/devstage/" && ls -la "$HOME/devstage"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
RECV
done
cat > .devstage/b/activate.sh <<'ACT'
# Device side: `source .devstage/b/activate.sh` unpacks the packages once per machine into
# $HOME/site and puts them (and the project's root) on PYTHONPATH. Safe to source again.
_b=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
if [[ ! -f $HOME/site/.ok || "$(cat $HOME/site/.ok)" != "$(cat "$_b/sha256")" ]]; then
  for _p in part00 part01; do
    if [[ ! -f $HOME/devstage/$_p ]]; then
      echo "activate: $_p is not on this machine (it was given back?): make calls 1 and 2 again" >&2; return 1
    fi
  done
  cat $HOME/devstage/part00 $HOME/devstage/part01 "$_b/part02" > $HOME/devstage/site.tar.xz
  if [[ "$(sha256sum $HOME/devstage/site.tar.xz | cut -d' ' -f1)" != "$(cat "$_b/sha256")" ]]; then
    echo "activate: parts do not match (staged from another build?): run this script and calls 1-2 again" >&2; return 1
  fi
  rm -rf $HOME/site && mkdir -p $HOME/site && xz -T0 -dc $HOME/devstage/site.tar.xz | tar -x -C $HOME/site \
    && cat "$_b/sha256" > $HOME/site/.ok && echo "activate: unpacked into $HOME/site"
fi
export PYTHONPATH=$HOME/site:$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
ACT
chmod +x .devstage/p0/recv.sh .devstage/p1/recv.sh
du -sh .devstage/p0 .devstage/p1 .devstage/b
