#!/usr/bin/env bash
# Prove the Dockerfile's recipe runs, without Docker or an image registry.
#
# What it does: builds a Debian bookworm root filesystem from Debian's own packages
# (debootstrap, variant minbase, the package set of debian:bookworm-slim), replays the
# Dockerfile's steps in it with chroot (apt-get line, COPY, pip installs, numba kernel
# compile, useradd), then, as uid 1000 in /data like the image's USER/WORKDIR, runs the
# demo's first stages at toy size: `data simulate` (SUMO), `ensemble-train`, `predict` and
# `cluster`. Not run in CI; the recorded output is docker/rootfs_check.log.
#
# How equivalent it is (see docker/README.md for the step-by-step map):
#   * Base. The Dockerfile's FROM is python:3.11-slim-bookworm = debian:bookworm-slim +
#     ca-certificates/netbase/tzdata + CPython 3.11 built from source under /usr/local, with
#     only the Debian libraries CPython's modules link kept. Here: bookworm minbase + Debian's
#     python3 (3.11.2) + python3-venv, and a venv at /opt/venv on PATH standing in for
#     /usr/local's `python`/`pip`. Neither base carries X11 or GL libraries, so the
#     Dockerfile's apt-get line is what has to supply SUMO's (the log shows which package
#     provides each system library the sumo binary loads). Differences: CPython patch level
#     (3.11.2 vs the image's latest 3.11.x) and pip's version (bookworm's 23.0.1).
#   * torch. The Dockerfile installs torch==2.13.0 from https://download.pytorch.org/whl/cpu.
#     That index is not reachable from this machine, so by default (TORCH_SOURCE=local) the
#     same CPU build, torch-2.13.0+cpu, is taken from a local wheel directory (WHEELS,
#     default /opt/wheels, bind-mounted read-only into the chroot) with --find-links; torch's
#     own dependencies come from PyPI. TORCH_SOURCE=pytorch-index runs the Dockerfile's
#     exact command instead. Either way the script fails if the installed torch is not a
#     +cpu build or any nvidia-* package got installed.
#   * Everything else (`pip install '.[cluster]'`, the kernels, the user, the runs) is the
#     Dockerfile's command verbatim, with the image's ENV, from PyPI.
#
# Usage (as root, on a Debian/Ubuntu host with debootstrap; network to deb.debian.org and PyPI):
#   docker/rootfs_check.sh
# Environment:
#   ROOTFS=/tmp/teachers-rootfs   root filesystem; reused when it exists (delete it, after
#                                 checking `grep $ROOTFS /proc/mounts` lists nothing, for a fresh one)
#   LOG=docker/rootfs_check.log   where the output is teed (overwritten)
#   TORCH_SOURCE=local|pytorch-index   (default local, see above)
#   WHEELS=/opt/wheels            directory holding torch-2.13.0+cpu-cp311-*.whl (local mode)
#   SRC=worktree|<git ref>        what is copied to /opt/teachers: the working tree, as
#                                 `docker build .` would, or a commit via git archive
#   MIRROR=http://deb.debian.org/debian
#   HOST_CA=<host CA bundle>      default: the host's $PIP_CERT. Where HTTPS goes through a
#                                 TLS-inspecting proxy (as on the machine that made the log),
#                                 pip in the chroot must trust the proxy's CA: the file is
#                                 bind-mounted read-only at /mnt/host-ca.crt and PIP_CERT
#                                 points there (a `docker build` there would need the same);
#                                 HOST_CA= (empty) turns this off
# Idempotent: the rootfs is made once (marker file), mounts are checked before mounting and
# all removed on exit (trap), the install steps are re-run (cheap when satisfied) and the
# runs' output directory (/data/runs/check) is recreated each time.
set -euo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
ROOTFS=${ROOTFS:-/tmp/teachers-rootfs}
ROOTFS=${ROOTFS%/}
LOG=${LOG:-$REPO/docker/rootfs_check.log}
TORCH_SOURCE=${TORCH_SOURCE:-local}
WHEELS=${WHEELS:-/opt/wheels}
SRC=${SRC:-worktree}
MIRROR=${MIRROR:-http://deb.debian.org/debian}
HOST_CA=${HOST_CA-${PIP_CERT:-}}
SUITE=bookworm
DETAIL=${ROOTFS}.logs   # full apt/pip output, outside the rootfs and the repo
MARKER=$ROOTFS/.teachers-rootfs-complete

[[ $(id -u) -eq 0 ]] || { echo "run as root (debootstrap, mount, chroot)" >&2; exit 1; }
[[ $ROOTFS == /* && $ROOTFS != / ]] || { echo "ROOTFS must be an absolute path, not /" >&2; exit 1; }
case $TORCH_SOURCE in local|pytorch-index) ;; *) echo "TORCH_SOURCE: local|pytorch-index" >&2; exit 1;; esac

mkdir -p "$DETAIL" "$(dirname "$LOG")"
exec > >(tee "$LOG") 2>&1

T0=$SECONDS
STEP_NAMES=()
STEP_TIMES=()
STEP_NAME=""
STEP_T0=0

end_step() {
    if [[ -n $STEP_NAME ]]; then
        STEP_NAMES+=("$STEP_NAME")
        STEP_TIMES+=("$((SECONDS - STEP_T0))")
        echo "--- done: $STEP_NAME ($((SECONDS - STEP_T0)) s)"
    fi
    STEP_NAME=""
}

step() {
    end_step
    STEP_NAME=$1
    STEP_T0=$SECONDS
    echo
    echo "=== [$(date -u +%H:%M:%S)] $1"
}

# Commands inside the chroot run with the image's environment only (env -i: nothing of the
# host's PIP_*/PATH leaks in) and stdin from /dev/null, as in `docker build`.
IMAGE_ENV=(
    PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
    LANG=C.UTF-8
    PIP_NO_CACHE_DIR=1
    PYTHONDONTWRITEBYTECODE=1
    TEACHERS_NO_PROGRESS=1
    NUMBA_CACHE_DIR=/opt/numba-cache
)

# as_root DIR CMD: a RUN line (root, WORKDIR DIR). Printed before it runs.
as_root() {
    local dir=$1 cmd=$2
    echo "+ [root $dir] $cmd"
    chroot "$ROOTFS" /usr/bin/env -i "${IMAGE_ENV[@]}" HOME=/root \
        /bin/bash -c "set -euo pipefail; cd $dir; $cmd" </dev/null
}

# as_user CMD: what `docker run` would do (USER 1000, WORKDIR /data, HOME from /etc/passwd).
as_user() {
    local cmd=$1
    echo "+ [uid 1000 /data] $cmd"
    chroot --userspec=1000:1000 "$ROOTFS" /usr/bin/env -i "${IMAGE_ENV[@]}" \
        HOME=/home/teachers USER=teachers /bin/bash -c "set -euo pipefail; cd /data; $cmd" </dev/null
}

# quiet NAME FUNC ARGS...: run a noisy command with its full output in $DETAIL/NAME.log;
# print the last lines (all of the last 60 where it fails).
quiet() {
    local name=$1 lines=${QUIET_LINES:-4}
    shift
    local out=$DETAIL/$name.log
    if "$@" >"$out" 2>&1; then
        echo "  ($(wc -l <"$out") lines of output in $out; last $lines:)"
        tail -n "$lines" "$out" | sed 's/^/  | /'
    else
        local rc=$?
        echo "  FAILED (exit $rc); last 60 lines of $out:"
        tail -n 60 "$out" | sed 's/^/  | /'
        return "$rc"
    fi
}

mounted() { mountpoint -q "$1"; }

unmount_all() {
    # Every mount under ROOTFS, deepest first (also those a killed earlier run left behind).
    local m
    while read -r m; do
        umount "$m" 2>/dev/null || umount -l "$m" || echo "warning: could not unmount $m" >&2
    done < <(awk -v r="$ROOTFS" '$2 == r || index($2, r "/") == 1 { print $2 }' /proc/self/mounts \
             | sort -r)
}

cleanup() {
    local rc=$?
    end_step
    unmount_all
    if [[ ${#STEP_NAMES[@]} -gt 0 ]]; then
        echo
        echo "=== step wall times"
        local i
        for i in "${!STEP_NAMES[@]}"; do
            printf '  %5s s  %s\n' "${STEP_TIMES[$i]}" "${STEP_NAMES[$i]}"
        done
        printf '  %5s s  total\n' "$((SECONDS - T0))"
    fi
    if [[ $rc -eq 0 ]]; then
        echo "=== RESULT: OK (rootfs $ROOTFS, log ${LOG#"$REPO"/})"
    else
        local failed=setup
        [[ ${#STEP_NAMES[@]} -gt 0 ]] && failed=${STEP_NAMES[-1]}
        echo "=== RESULT: FAILED (exit $rc) at step: $failed"
    fi
}
trap cleanup EXIT
trap 'exit 130' INT TERM

step "host and inputs"
echo "date:     $(date -u +%Y-%m-%dT%H:%M:%SZ)"
echo "host:     $(. /etc/os-release && echo "$PRETTY_NAME"), kernel $(uname -r), $(nproc) cores"
echo "repo:     the checkout of this script @ $(git -C "$REPO" rev-parse --short HEAD)"
echo "source:   $SRC$([[ $SRC != worktree ]] && echo " = $(git -C "$REPO" rev-parse --short "$SRC")")  (uncommitted changes under the copied paths: $(git -C "$REPO" status \
    --porcelain -- pyproject.toml README.md teachers pipelines | wc -l) files)"
echo "rootfs:   $ROOTFS  (suite $SUITE, mirror $MIRROR)"
echo "torch:    TORCH_SOURCE=$TORCH_SOURCE$([[ $TORCH_SOURCE == local ]] && echo ", WHEELS=$WHEELS")"
echo "Dockerfile FROM: $(grep -m1 '^FROM' "$REPO/Dockerfile")"

step "root filesystem (debootstrap --variant=minbase $SUITE + python3 python3-venv)"
if [[ -f $MARKER ]]; then
    echo "reusing $ROOTFS (made $(cat "$MARKER"))"
else
    if [[ -e $ROOTFS && -n $(ls -A "$ROOTFS" 2>/dev/null) ]]; then
        unmount_all
        if [[ -x $ROOTFS/usr/bin/python3 && -x $ROOTFS/usr/bin/apt-get ]] \
            && chroot "$ROOTFS" dpkg-query -W python3-venv >/dev/null 2>&1; then
            echo "$ROOTFS: a finished debootstrap without this script's marker; adopting it"
        else
            echo "$ROOTFS exists but is not a finished rootfs: remove it (after checking" \
                 "\`grep $ROOTFS /proc/mounts\` lists nothing) and run again" >&2
            exit 1
        fi
    else
        command -v debootstrap >/dev/null || { echo "apt-get install debootstrap" >&2; exit 1; }
        QUIET_LINES=2 quiet debootstrap debootstrap --variant=minbase \
            --include=python3,python3-venv,ca-certificates "$SUITE" "$ROOTFS" "$MIRROR"
    fi
    date -u +%Y-%m-%dT%H:%M:%SZ >"$MARKER"
fi
echo "os-release: $(. "$ROOTFS/etc/os-release" && echo "$PRETTY_NAME") (debian_version $(cat "$ROOTFS/etc/debian_version"))"
echo "packages:   $(chroot "$ROOTFS" dpkg-query -W | wc -l) installed"
echo "system python: $(chroot "$ROOTFS" /usr/bin/python3 --version)"

step "mounts (/proc, a Docker-like /dev, /sys read-only, $WHEELS read-only)"
mkdir -p "$ROOTFS/proc" "$ROOTFS/dev" "$ROOTFS/sys"
mounted "$ROOTFS/proc" || mount -t proc proc "$ROOTFS/proc"
mounted "$ROOTFS/sys" || mount -t sysfs -o ro,nosuid,nodev,noexec sysfs "$ROOTFS/sys"
if ! mounted "$ROOTFS/dev"; then
    # What Docker gives a container: a tmpfs /dev with the basic nodes, devpts, a 64 MiB shm.
    mount -t tmpfs -o mode=755,nosuid tmpfs "$ROOTFS/dev"
    for node in "null 1 3" "zero 1 5" "full 1 7" "random 1 8" "urandom 1 9" "tty 5 0"; do
        read -r name major minor <<<"$node"
        mknod -m 666 "$ROOTFS/dev/$name" c "$major" "$minor"
    done
    ln -s /proc/self/fd "$ROOTFS/dev/fd"
    ln -s /proc/self/fd/0 "$ROOTFS/dev/stdin"
    ln -s /proc/self/fd/1 "$ROOTFS/dev/stdout"
    ln -s /proc/self/fd/2 "$ROOTFS/dev/stderr"
    mkdir -p "$ROOTFS/dev/pts" "$ROOTFS/dev/shm"
    mount -t devpts -o newinstance,ptmxmode=0666,mode=620 devpts "$ROOTFS/dev/pts"
    ln -s pts/ptmx "$ROOTFS/dev/ptmx"
    mount -t tmpfs -o mode=1777,size=64m,nosuid,nodev shm "$ROOTFS/dev/shm"
fi
if [[ $TORCH_SOURCE == local ]]; then
    ls "$WHEELS"/torch-2.13.0+cpu-cp311-*.whl >/dev/null \
        || { echo "no torch-2.13.0+cpu-cp311 wheel in $WHEELS" >&2; exit 1; }
    mkdir -p "$ROOTFS/mnt/wheels"
    if ! mounted "$ROOTFS/mnt/wheels"; then
        mount --bind "$WHEELS" "$ROOTFS/mnt/wheels"
        mount -o remount,bind,ro "$ROOTFS/mnt/wheels"
    fi
fi
if [[ -n $HOST_CA ]]; then
    [[ -f $HOST_CA ]] || { echo "HOST_CA=$HOST_CA is not a file" >&2; exit 1; }
    touch "$ROOTFS/mnt/host-ca.crt"
    if ! mounted "$ROOTFS/mnt/host-ca.crt"; then
        mount --bind "$HOST_CA" "$ROOTFS/mnt/host-ca.crt"
        mount -o remount,bind,ro "$ROOTFS/mnt/host-ca.crt"
    fi
    IMAGE_ENV+=(PIP_CERT=/mnt/host-ca.crt)
    echo "pip trusts the host's CA bundle $HOST_CA (PIP_CERT=/mnt/host-ca.crt in the chroot)"
fi
# As `docker build` does: the host's resolver configuration.
cp -L /etc/resolv.conf "$ROOTFS/etc/resolv.conf"
awk -v r="$ROOTFS" 'index($2, r "/") == 1 { printf "  %-32s %-8s %s\n", $2, $3, $4 }' /proc/self/mounts

step "Dockerfile: ENV + the base image's pip (venv /opt/venv on PATH)"
as_root / "test -x /opt/venv/bin/python || python3 -m venv /opt/venv"
as_root / "python --version; pip --version"

# The package list is read from the Dockerfile, so the check follows it.
APT_PKGS=$(sed -n 's/.*apt-get install -y --no-install-recommends \([a-z0-9 .+-]*\)\\\?$/\1/p' \
    "$REPO/Dockerfile" | head -n 1 | xargs)
[[ -n $APT_PKGS ]] || { echo "no apt-get install line found in the Dockerfile" >&2; exit 1; }
step "Dockerfile RUN: apt-get install $APT_PKGS"
chroot "$ROOTFS" dpkg-query -W -f='${Package}\n' | sort >"$DETAIL/packages-before-apt.txt"
echo "before: $(chroot "$ROOTFS" dpkg-query -W -f='${Package} ${db:Status-Abbrev}\n' \
    $APT_PKGS 2>&1 | tr '\n' ';')"
QUIET_LINES=3 quiet apt as_root / "apt-get update \
    && apt-get install -y --no-install-recommends $APT_PKGS \
    && rm -rf /var/lib/apt/lists/*"
chroot "$ROOTFS" dpkg-query -W -f='${Package}\n' | sort >"$DETAIL/packages-after-apt.txt"
added=$(comm -13 "$DETAIL/packages-before-apt.txt" "$DETAIL/packages-after-apt.txt" | tr '\n' ' ')
echo "packages added by this step (all, where the rootfs was fresh): ${added:-none (already installed)}"
chroot "$ROOTFS" dpkg-query -W -f='  ${Package} ${Version}\n' $APT_PKGS

step "Dockerfile: WORKDIR /opt/teachers; COPY pyproject.toml README.md teachers pipelines"
rm -rf "$ROOTFS/opt/teachers"
mkdir -p "$ROOTFS/opt/teachers"
if [[ $SRC == worktree ]]; then
    cp -a "$REPO/pyproject.toml" "$REPO/README.md" "$REPO/teachers" "$REPO/pipelines" \
        "$ROOTFS/opt/teachers/"
else
    git -C "$REPO" archive "$SRC" pyproject.toml README.md teachers pipelines \
        | tar -x -C "$ROOTFS/opt/teachers"
fi
chown -R 0:0 "$ROOTFS/opt/teachers"
echo "copied: $(find "$ROOTFS/opt/teachers" -type f | wc -l) files, $(du -sh "$ROOTFS/opt/teachers" | cut -f1)"

step "Dockerfile RUN: pip install torch==2.13.0 (CPU build; TORCH_SOURCE=$TORCH_SOURCE)"
if [[ $TORCH_SOURCE == pytorch-index ]]; then
    QUIET_LINES=2 quiet pip-torch as_root /opt/teachers \
        "pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0"
else
    QUIET_LINES=2 quiet pip-torch as_root /opt/teachers \
        "pip install --find-links /mnt/wheels torch==2.13.0"
fi
{ grep -E '^(Processing|Downloading|Collecting|Looking in).*' "$DETAIL/pip-torch.log" | grep -i -E 'torch|Looking' \
    | head -n 3 | sed 's/^/  | /'; } || true
as_root / "python -c 'import torch; v = torch.__version__; print(\"torch\", v, \"cuda:\", torch.version.cuda); assert v.endswith(\"+cpu\"), v'"

step "Dockerfile RUN: pip install '.[cluster]'"
QUIET_LINES=3 quiet pip-project as_root /opt/teachers "pip install '.[cluster]'"
as_root / "! pip list 2>/dev/null | grep -i '^nvidia-' || { echo 'CUDA wheels were installed' >&2; exit 1; }"
as_root / "pip list 2>/dev/null | grep -i -E '^(teachers|torch|numpy|numba|eclipse-sumo|sumolib|dask|distributed|ray|pyarrow|polars|scikit-learn) '"

KERNELS_CMD=$(grep -o 'python[ -PIm]* teachers\.cluster\.kernels' "$REPO/Dockerfile" | head -n 1)
[[ -n $KERNELS_CMD ]] || { echo "no teachers.cluster.kernels step found in the Dockerfile" >&2; exit 1; }
step "Dockerfile RUN: $KERNELS_CMD"
# A fresh layer: no cache left from an earlier run of this script.
rm -rf "$ROOTFS/opt/numba-cache"
as_root /opt/teachers "$KERNELS_CMD"
as_root / "echo \"\$(find /opt/numba-cache -type f | wc -l) files in /opt/numba-cache:\"; ls /opt/numba-cache; \
    python -c 'import hashlib, os, teachers.cluster.kernels as k; d = os.path.dirname(k.__file__); print(\"installed kernels:\", d, \"-> cache dir cluster_\" + hashlib.sha1(d.encode()).hexdigest())'"

step "Dockerfile RUN: useradd --uid 1000 teachers; /data; chown /opt/numba-cache"
as_root / "if id teachers >/dev/null 2>&1; then echo 'user teachers exists'; \
    else useradd --create-home --uid 1000 teachers; fi \
    && mkdir -p /data && chown 1000:1000 /data \
    && chown -R 1000:1000 /opt/numba-cache"
as_user "id; echo HOME=\$HOME; pwd"

step "image: versions (python, torch, numba, SUMO) and SUMO's system libraries"
as_user "python --version; teachers --version; python -c 'import torch, numpy, numba; print(\"torch\", torch.__version__, \"threads\", torch.get_num_threads()); print(\"numpy\", numpy.__version__, \"numba\", numba.__version__)'"
as_user "python -c 'import dask, distributed, ray; print(\"dask\", dask.__version__, \"distributed\", distributed.__version__, \"ray\", ray.__version__)'"
# (whole output captured, not piped into head: SUMO exits non-zero on a closed pipe)
as_user "v=\$(sumo --version 2>&1); echo \"\${v%%\$'\\n'*}\""
as_user "v=\$(netgenerate --version 2>&1); echo \"\${v%%\$'\\n'*}\""
# Every library the sumo binary loads from the system (the rest ship in eclipse_sumo.libs),
# and the Debian package that provides it. None may be missing.
mkdir -p "$ROOTFS/opt/check"
cat >"$ROOTFS/opt/check/sumo_libs.sh" <<'EOF_LIBS'
#!/bin/bash
set -euo pipefail
bin=$(python -c 'import os, sumo; print(os.path.join(sumo.SUMO_HOME, "bin", "sumo"))')
echo "sumo binary: $bin"
missing=0
for exe in "$(dirname "$bin")"/*; do
    if ldd "$exe" 2>&1 | grep 'not found' | sed "s|^|$(basename "$exe"):|"; then missing=1; fi
done
[[ $missing -eq 0 ]] || { echo "SUMO binaries: missing libraries" >&2; exit 1; }
echo "all $(ls "$(dirname "$bin")" | wc -l) binaries in $(dirname "$bin") load (ldd: nothing not found)"
echo "system libraries the sumo binary loads (the rest ship in eclipse_sumo.libs), by package:"
ldd "$bin" | awk '$2 == "=>" && $3 ~ /^\// && $3 !~ /eclipse_sumo[.]libs/ { print $3 }' | sort -u |
while read -r lib; do
    pkg=""
    for cand in "$lib" "/usr$lib" "${lib#/usr}" "$(readlink -f "$lib")"; do
        pkg=$(dpkg -S "$cand" 2>/dev/null | cut -d: -f1 | head -n 1) && [[ -n $pkg ]] && break
    done
    printf '  %-42s %s\n' "$lib" "${pkg:-?}"
done
EOF_LIBS
chmod 755 "$ROOTFS/opt/check/sumo_libs.sh"
as_user "/opt/check/sumo_libs.sh"

step "image: the demo's first stages at toy size (uid 1000, /data)"
TINY="--set model.hidden_dim=16 --set model.num_heads=2 --set model.grid_channels=8 \
--set model.grid_extent_m=16.0 --set model.voxel_size_m=4.0 --set features.max_agents=4 \
--set features.max_lanes=8 --set optim.batch_size=8 --set num_threads=1"
R=runs/check
as_user "rm -rf $R && mkdir -p $R && touch /tmp/before-stages"
as_user "time teachers data simulate --seed 0 --duration 30 --network grid --out $R/data/train"
as_user "time teachers data simulate --seed 1 --duration 20 --network grid --out $R/data/val"
as_user "teachers data inspect $R/data/train"
as_user "time teachers ensemble-train --config /opt/teachers/pipelines/train/member.yaml $TINY \
    --members 2 --seeds 0,1 --lrs 0.002 --epochs 1 --backend serial \
    --train $R/data/train --val $R/data/val --out $R/ensemble"
as_user "time teachers predict --ensemble $R/ensemble --shards $R/data/train --batch-size 8 \
    --backend serial --out $R/predictions/train"
as_user "time teachers cluster --predictions $R/predictions/train --J 6 --out $R/targets/train"
as_user "python -c 'import json, sys, pyarrow.parquet as pq; d = sys.argv[1]; m = json.load(open(d + \"/manifest.json\")); t = pq.read_table(d + \"/\" + m[\"shards\"][0][\"name\"]); print(m[\"kind\"], m[\"num_scenarios\"], \"scenarios,\", m[\"num_rows\"], \"targets, members\", m[\"members\"]); print(\"columns\", t.schema.names, \"confidence sum of the first scenario %.3f\" % sum(t.column(\"confidence\").to_pylist()[:6]))' $R/targets/train"
# The image's precompiled k-means kernels must have been used: nothing new in the cache.
as_user "new=\$(find /opt/numba-cache -type f -newer /tmp/before-stages | wc -l); \
    echo \"numba cache files written during the stages: \$new\"; [[ \$new -eq 0 ]] \
    || { echo 'cluster recompiled its kernels: the image cache was not used' >&2; exit 1; }"
as_user "find $R -maxdepth 3 | sort | head -n 40; du -sh $R"
end_step
